"""The docs site builds from one command with no warnings (docs/conf.py), and holds what it promises:
a page per registered env, the manual's observation table made from the layout, an API page per
public module and every subcommand in the command line reference."""

import importlib
import re
import subprocess
import sys
from pathlib import Path
from pkgutil import walk_packages

import pytest

from lunar_gym.cli import build_parser
from lunar_gym.envs import ENV_IDS
from lunar_gym.envs.spec import BIAS_OBSERVATION, OBSERVATION

ROOT = Path(__file__).resolve().parents[1]
#: The command the README and CONTRIBUTING.md name; the test builds into a temporary folder instead.
COMMAND = "python -m sphinx -W --keep-going -b html docs docs/_build/html"


def test_the_readme_and_contributing_name_the_build_command():
    assert COMMAND in (ROOT / "README.md").read_text()
    assert COMMAND in (ROOT / "CONTRIBUTING.md").read_text()


def test_the_test_extra_installs_what_the_docs_extra_does():
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = meta["optional-dependencies"]
    assert set(extras["docs"]) <= set(extras["test"])


def test_the_docs_build_without_warnings(tmp_path):
    """One test, one build: the build writes its generated pages into docs/, so two must not run
    at once (as a fixture, each xdist worker would build)."""
    args = COMMAND.split()[1:-1] + ["-q", "-d", str(tmp_path / "doctrees"), str(tmp_path / "html")]
    run = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, f"the docs build failed or warned:\n{run.stderr[-20000:]}"
    html = tmp_path / "html"

    for env_id in ENV_IDS:  # a page per registered id, in Gymnasium's manner
        page = (html / "envs" / f"{env_id.split('/')[-1]}.html").read_text()
        assert f"gymnasium.make(&quot;{env_id}&quot;)" in page and "Observation Space" in page

    manual = (html / "envs" / "FamilyKeeping-v0.html").read_text()
    table = manual[manual.index("<p>index</p></th>") :].split("</table>")[0]
    names = re.findall(
        r'<td><p>[0-9-]+</p></td>\n<td><p><code[^>]*><span class="pre">(\w+)<', table
    )
    assert names == [e.name for e in OBSERVATION + BIAS_OBSERVATION]

    for pkg in ("lunar_gym", "controllers"):
        for info in walk_packages(importlib.import_module(pkg).__path__, pkg + "."):
            if not any(part.startswith("_") for part in info.name.split(".")):
                assert (html / "api" / f"{info.name}.html").is_file(), info.name

    commands = re.search(r"\{([\w,-]+)\}", build_parser().format_usage()).group(1).split(",")
    cli = (html / "cli.html").read_text()
    assert [c for c in commands if f'id="lunar-gym-{c}"' not in cli] == []


def _tables():
    """docs/figures/tables.py as a module (it is a script)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("tables", ROOT / "docs" / "figures" / "tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_results_table_names_a_table_of_its_data(capsys):
    """Each ``results-table`` directive of a docs page names a table of tables.py (and, with
    ``NAME:FILE``, a data file there is), and the table prints from its data; the study pages
    carry their tables this way rather than copied by hand."""
    tables = _tables()
    found = {}
    for page in sorted((ROOT / "docs").rglob("*.md")):
        for arg in re.findall(r"^\s*```\{results-table\}\s+(\S+)", page.read_text(), re.M):
            found.setdefault(page.relative_to(ROOT).as_posix(), []).append(arg)
    results = {p.relative_to(ROOT).as_posix() for p in (ROOT / "docs" / "results").glob("*.md")}
    studies = results - {f"docs/results/{p}.md" for p in ("index", "layout", "speed", "paper")}
    assert studies and studies <= set(found), sorted(studies - set(found))
    for page, args in found.items():
        for arg in args:
            name, _, file = arg.partition(":")
            assert name in tables.TABLES, (page, arg)
            assert not file or (ROOT / "docs" / "figures" / file).is_file(), (page, arg)
            getattr(tables, name)(*([file] if file else []))
            assert "|---" in capsys.readouterr().out, (page, arg)


def test_the_readme_is_a_front_door():
    """The README stays short and links only to docs pages and figures that exist."""
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 300
    links = re.findall(r"\]\((docs/[^)#\s]+)", text)
    assert any(link.startswith("docs/results/") for link in links)
    assert [link for link in links if not (ROOT / link).is_file()] == []


def test_the_gallery_runs_all_but_the_training_example_when_asked(monkeypatch):
    """examples/ is the docs' gallery: each script has the title sphinx-gallery needs, and the
    build runs them only when LUNAR_GYM_DOCS_GALLERY asks (1: all but the training one)."""
    scripts = sorted((ROOT / "examples").glob("*.py"))
    assert len(scripts) >= 8 and (ROOT / "examples" / "GALLERY_HEADER.rst").is_file()
    for script in scripts:
        title = script.read_text().split('"""')[1].strip().splitlines()
        assert len(title) >= 2 and set(title[1]) == {"="} and len(title[1]) >= len(title[0]), script
    monkeypatch.syspath_prepend(str(ROOT / "docs"))
    for value, runs in (("", False), ("1", True), ("all", True)):
        monkeypatch.setenv("LUNAR_GYM_DOCS_GALLERY", value)
        sys.modules.pop("conf", None)
        conf = importlib.import_module("conf")
        gallery = conf.sphinx_gallery_conf
        assert gallery["plot_gallery"] is runs
        ran = [s.name for s in scripts if re.search(gallery["filename_pattern"], str(s))]
        training = [s.name for s in scripts if "train" in s.name]
        assert training and set(training).isdisjoint(ran) == (value != "all")
        assert len(ran) == len(scripts) - (len(training) if value != "all" else 0)
    sys.modules.pop("conf", None)
