import json
from pathlib import Path

import pytest

REFERENCE = Path(__file__).resolve().parents[1].parent / "shared" / "reference" / "jpl_orbits.json"


@pytest.fixture(scope="session")
def jpl():
    """The JPL reference orbits (shared/reference/jpl_orbits.json next to the repository)."""
    if not REFERENCE.exists():
        pytest.skip(f"reference data {REFERENCE} not found")
    return json.loads(REFERENCE.read_text())
