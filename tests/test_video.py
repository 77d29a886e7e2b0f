"""Episode videos through Gymnasium's RecordVideo (issue 31, item 4; the video extra)."""

import json

import pytest

from lunar_gym.cli import main as cli

pytest.importorskip("moviepy")
imageio = pytest.importorskip("imageio")

TIMINGS = ("solve_ms_median", "solve_ms_p95", "solve_ms_p99", "solve_ms_max")


def _frames(path) -> int:
    with imageio.get_reader(path) as reader:
        return sum(1 for _ in reader)


def test_simulate_records_its_episode_and_flies_it_the_same(tmp_path, capsys):
    """Two revolutions of the NMPC: 41 frames (the reset's and one per decision) that imageio
    reads back, and the same episode as without the video."""
    argv = ["simulate", "--env", "lunar_gym/L2Halo-v0", "--controller", "fixed_chi", "--revs", "2"]
    video = tmp_path / "out.mp4"
    assert cli([*argv, "--video", str(video), "--json", str(tmp_path / "with.json")]) == 0
    assert str(video) in capsys.readouterr().out
    assert _frames(video) >= 40
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no leftovers
    assert cli([*argv, "--json", str(tmp_path / "without.json")]) == 0
    a, b = (json.loads((tmp_path / f"{k}.json").read_text()) for k in ("with", "without"))
    assert {k: v for k, v in a.items() if k not in TIMINGS} == {
        k: v for k, v in b.items() if k not in TIMINGS
    }


def test_evaluate_records_the_first_episodes_of_each_policy(tmp_path, capsys):
    out = tmp_path / "videos"
    argv = ["evaluate", "--env", "L2Halo-v0", "--episodes", "3", "--revs", "0.25", "--policy",
            "zero", "--video", str(out), "--video-episodes", "2"]  # fmt: skip
    assert cli(argv) == 0
    assert sorted(p.name for p in out.iterdir()) == ["zero-episode-0.mp4", "zero-episode-1.mp4"]
    assert all(_frames(p) >= 5 for p in out.iterdir())


def test_recording_needs_an_rgb_array_env():
    import gymnasium as gym

    from lunar_gym.video import record, slug

    with pytest.raises(ValueError, match="rgb_array"):
        record(gym.make("lunar_gym/L2Halo-v0"), "unused", "x")
    assert slug("nmpc:fixed_chi,r=0.1") == "nmpc_fixed_chi_r=0.1"
