"""Every recipe of CONTRIBUTING.md, run: its code blocks applied to a copy of the repository.

A recipe's block whose first line is ``# PATH, after: TEXT`` (``before: TEXT``) goes into PATH after
(before) the one line that contains TEXT; ``# PATH, new file`` is a new file; a block that begins
with ``# run`` is run, in a fresh interpreter, on the changed copy. All recipes change one copy
(their edits compose), so that the env's kernels compile once for all of them; the test fails
naming the recipe and the block that no longer fits the code.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONTRIBUTING = ROOT / "CONTRIBUTING.md"
EDIT = re.compile(
    r"^# (?P<path>[\w./-]+\.py), (?:(?P<where>after|before): (?P<anchor>.+)|new file)$"
)


def recipes() -> dict[str, list[str]]:
    """The python blocks of each recipe (``### `` section under ``## Recipes``), in order."""
    text = CONTRIBUTING.read_text()
    section = text.split("\n## Recipes\n", 1)[1]
    out: dict[str, list[str]] = {}
    for part in re.split(r"\n### ", section)[1:]:
        title, body = part.split("\n", 1)
        out[title.strip()] = re.findall(r"```python\n(.*?)```", body, flags=re.S)
    return out


def apply(block: str, tree: Path, recipe: str) -> None:
    """Apply one edit block to the copy ``tree``."""
    first, rest = block.split("\n", 1)
    m = EDIT.match(first)
    assert m, f"{recipe}: a block that is neither an edit nor '# run': {first!r}"
    path = tree / m["path"]
    if m["where"] is None:
        assert not path.exists(), f"{recipe}: {m['path']} exists already"
        path.write_text(rest)
        return
    lines = path.read_text().split("\n")
    hits = [i for i, line in enumerate(lines) if m["anchor"].strip() in line]
    assert len(hits) == 1, (
        f"{recipe}: {m['path']} has {len(hits)} lines containing {m['anchor']!r} (the recipe's "
        "anchor must name one line: mend the recipe)"
    )
    at = hits[0] + (1 if m["where"] == "after" else 0)
    lines[at:at] = rest.rstrip("\n").split("\n")
    path.write_text("\n".join(lines))


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    """A copy of the packages with every recipe's edits applied."""
    out = tmp_path_factory.mktemp("recipes")
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for pkg in ("lunar_gym", "controllers"):
        shutil.copytree(ROOT / pkg, out / pkg, ignore=ignore)
    for recipe, blocks in recipes().items():
        for block in blocks:
            if not block.startswith("# run"):
                apply(block, out, recipe)
    return out


def test_every_recipe_has_a_run_block():
    have = recipes()
    assert {"Add a reward term", "Add a disturbance component", "Add an observation entry",
            "Add a controller", "Add an env id"} <= set(have)  # fmt: skip
    for recipe, blocks in have.items():
        for block in blocks:
            first = block.split("\n", 1)[0]
            assert first == "# run" or EDIT.match(first), f"{recipe}: {first!r}"


def test_the_recipes_run(tree):
    env = dict(os.environ, PYTHONPATH=str(tree), MPLBACKEND="Agg")
    failed = []
    for recipe, blocks in recipes().items():
        for block in blocks:
            if block.startswith("# run"):
                r = subprocess.run([sys.executable, "-c", block], cwd=tree, env=env,
                                   capture_output=True, text=True, timeout=1500)  # fmt: skip
                if r.returncode:
                    failed.append(f"--- {recipe}:\n{r.stderr[-3000:]}")
    assert not failed, "\n".join(failed)


def test_every_family_kind_has_its_defaults():
    from controllers.nmpc import DEFAULT_HORIZONS, DEFAULT_SUBSTEPS
    from lunar_gym.envs.settings import DEFAULT_FILTER_SUBSTEPS
    from lunar_gym.family_model.model import KINDS

    for table in (DEFAULT_FILTER_SUBSTEPS, DEFAULT_HORIZONS, DEFAULT_SUBSTEPS):
        assert set(KINDS) <= set(table)
