"""Rollouts as Minari datasets, and behaviour cloning from one (issue 31, item 6; the data
extra)."""

import numpy as np
import pytest

from lunar_gym.cli import main as cli

minari = pytest.importorskip("minari")


@pytest.fixture
def written(tmp_path, monkeypatch):
    """Two episodes of the NMPC (half a revolution each) written by `lunar-gym dataset`."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    argv = ["dataset", "--env", "L2Halo-v0", "--policy", "nmpc:fixed_chi", "--episodes", "2",
            "--revs", "0.5", "--seed", "3", "--out", str(tmp_path)]  # fmt: skip
    assert cli(argv) == 0
    return tmp_path, "lunar_gym/L2Halo/nmpc_fixed_chi-v0"


def test_a_dataset_holds_the_episodes_and_steps_written(written):
    import gymnasium as gym

    from controllers.specs import make_policy
    from lunar_gym.rollout import rollout

    _, name = written
    data = minari.load_dataset(name)
    episodes = list(data.iterate_episodes())
    env = gym.make("lunar_gym/L2Halo-v0", revolutions=0.5)
    runs = [rollout(env, make_policy("nmpc:fixed_chi", env), seed=s) for s in (3, 4)]
    assert data.total_episodes == 2 and data.total_steps == sum(r.dv_mps.size for r in runs)
    for ep, r in zip(episodes, runs, strict=True):
        n = r.dv_mps.size
        assert ep.observations.shape == (n + 1, 19) and ep.actions.shape == (n, 3)
        assert ep.rewards.shape == ep.terminations.shape == ep.truncations.shape == (n,)
        assert ep.truncations[-1] or ep.terminations[-1]
        np.testing.assert_array_equal(ep.rewards, r.rewards)  # the same episodes as unrecorded
        np.testing.assert_array_equal(ep.infos["dv_mps"][1:], r.dv_mps)
        np.testing.assert_array_equal(ep.infos["distance_km"], r.distance_km)
        assert ep.infos["true_state"].shape == (n + 1, 6)
    assert data.spec.env_spec.id == "lunar_gym/L2Halo-v0"
    assert data.storage.metadata["algorithm_name"] == "nmpc:fixed_chi"


def test_distill_clones_a_dataset_into_a_network_that_flies(written, capsys):
    pytest.importorskip("torch")
    path, name = written
    out = path / "clone"
    assert cli(["distill", "--dataset", str(path / name), "--out", str(out)]) == 0
    assert "labelled states" in capsys.readouterr().out
    argv = ["evaluate", "--env", "L2Halo-v0", "--episodes", "1", "--revs", "0.25", "--policy",
            str(out / "distilled.npz")]  # fmt: skip
    assert cli(argv) == 0


def test_a_dataset_that_exists_is_not_overwritten(written, capsys):
    path, _ = written
    argv = ["dataset", "--env", "L2Halo-v0", "--policy", "zero", "--episodes", "1", "--revs",
            "0.25", "--id", "lunar_gym/L2Halo/nmpc_fixed_chi-v0", "--out", str(path)]  # fmt: skip
    assert cli(argv) == 2
    assert "already" in capsys.readouterr().err
