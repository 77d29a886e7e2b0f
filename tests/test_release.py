"""The release installs and flies (issue 31, item 7): the wheel built from the sdist, installed into
a fresh virtual environment outside the checkout without the rl extra, flies an episode of the NMPC
with the installed `lunar-gym`. Slow: it installs the core's dependencies (from pip's cache or
PyPI) and compiles the numba kernels and the NMPC's solver afresh, minutes."""

import os
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ("lunar_gym/data/manifest.json", "lunar_gym/data/L2_halo_south.npz",
           "controllers/policies/manifest.json", "controllers/policies/L2Halo_scratch.npz")  # fmt: skip


def _run(cmd, **kw):
    out = subprocess.run(cmd, capture_output=True, text=True, **kw)
    assert out.returncode == 0, (cmd, out.stdout[-3000:], out.stderr[-3000:])
    return out.stdout


@pytest.fixture(scope="module")
def dist(tmp_path_factory):
    pytest.importorskip("build")
    out = tmp_path_factory.mktemp("dist")
    _run([sys.executable, "-m", "build", "--outdir", str(out), str(ROOT)])
    return out


@pytest.mark.slow
def test_the_sdist_and_the_wheel_hold_the_shipped_data_and_pass_twine(dist):
    (wheel,) = dist.glob("*.whl")
    (sdist,) = dist.glob("*.tar.gz")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert set(SHIPPED) <= names
    assert any(n.startswith("lunar_gym/data/baselines/") for n in names)
    assert any(n.endswith("licenses/LICENSE") for n in names)
    top = sdist.name.removesuffix(".tar.gz")
    held = set(tarfile.open(sdist).getnames())
    assert {f"{top}/{n}" for n in (*SHIPPED, "CHANGELOG.md", "LICENSE")} <= held
    assert f"{top}/tests/data/jpl_orbits.json" in held
    _run([sys.executable, "-m", "twine", "check", "--strict", str(wheel), str(sdist)])


@pytest.mark.slow
def test_the_wheel_installs_outside_the_checkout_and_flies_the_nmpc(dist, tmp_path):
    (wheel,) = dist.glob("*.whl")
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", str(venv)])
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["LUNAR_GYM_CACHE"] = str(tmp_path / "cache")  # the NMPC's solver generated afresh
    _run([str(venv / "bin" / "pip"), "install", "-q", str(wheel)], env=env, cwd=tmp_path)
    where = _run([str(venv / "bin" / "python"), "-c", "import lunar_gym; print(lunar_gym.__file__)"],
                 env=env, cwd=tmp_path)  # fmt: skip
    assert str(venv) in where and str(ROOT) not in where
    probe = "import importlib.util as u; print(u.find_spec('torch'), u.find_spec('minari'))"
    found = _run([str(venv / "bin" / "python"), "-c", probe], env=env, cwd=tmp_path)
    assert found.split() == ["None", "None"]  # the core alone, without the rl or data extras
    out = _run([str(venv / "bin" / "lunar-gym"), "simulate", "--env", "lunar_gym/L2Halo-v0",
                "--controller", "fixed_chi", "--revs", "1"], env=env, cwd=tmp_path)  # fmt: skip
    assert "stayed in the tube" in out and "dV per revolution" in out
