"""The RL pipeline end to end: every algorithm trains briefly, resumes, and is evaluated next to the
NMPC; distillation; bad input."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("torch")

import lunar_gym  # noqa: F401,E402
from controllers.rl import SB3Policy, distill, load_policy, train  # noqa: E402
from lunar_gym.cli import _factory, main  # noqa: E402

FAST = {"revolutions": 1.0}


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_each_algorithm_trains_resumes_and_is_evaluated(algo, tmp_path, capsys):
    out = tmp_path / algo
    overrides = (
        {"n_steps": 64, "batch_size": 64}
        if algo == "ppo"
        else {"learning_starts": 50, "buffer_size": 2_000, "batch_size": 64}
    )
    model = train(algo, "lunar_gym/L2Halo-v0", 256, out, n_envs=2 if algo == "ppo" else 1,
                  eval_freq=128, eval_episodes=1, progress=False, env_kwargs=FAST, **overrides)  # fmt: skip
    assert model.num_timesteps >= 256
    for name in ("best.zip", "last.zip", "vecnormalize.pkl"):
        assert (out / name).exists(), name
    resumed = train(algo, "lunar_gym/L2Halo-v0", 384, out, n_envs=2 if algo == "ppo" else 1,
                    eval_freq=128, eval_episodes=1, progress=False, env_kwargs=FAST)  # fmt: skip
    assert 384 <= resumed.num_timesteps < 384 + 256  # continued, not restarted
    policy = SB3Policy(out / "best.zip", gym.make("lunar_gym/L2Halo-v0"))
    action, _ = policy.predict(np.zeros(19, np.float32))
    assert action.shape == (3,) and np.all(np.abs(action) <= 1)
    js = tmp_path / "eval.json"
    assert main(["evaluate", "--env", "lunar_gym/L2Halo-v0", "--episodes", "2", "--revs", "1",
                 "--policy", "nmpc:fixed_chi", "--policy", "zero", "--policy", str(out / "best.zip"),
                 "--json", str(js), "--plot", str(tmp_path / "eval.png")]) == 0  # fmt: skip
    rows = json.loads(js.read_text())
    assert [r["policy"] for r in rows] == ["nmpc:fixed_chi", "zero", str(out / "best.zip")]
    for r in rows:
        assert {"policy", "episodes", "success_rate", "dv_per_rev_mps", "distance_mean_km",
                "distance_max_km", "compute_ms_per_action"} <= set(r)  # fmt: skip
    assert rows[0]["success_rate"] == 1.0
    assert "ms/action" in capsys.readouterr().out


def test_distilled_policy_imitates_the_nmpc(tmp_path):
    student, report = distill("lunar_gym/L2Halo-v0", _factory("fixed_chi"), tmp_path, iterations=2,
                              episodes=2, epochs=120, env_kwargs=FAST)  # fmt: skip
    assert 2 * 20 < report.samples <= 2 * 2 * 20 and np.isfinite(report.train_loss)  # DAgger adds
    env = gym.make("lunar_gym/L2Halo-v0", **FAST)
    loaded = load_policy(str(tmp_path / "distilled.pt"), env)
    obs, _ = env.reset(seed=0)
    assert np.allclose(loaded.predict(obs)[0], student.predict(obs)[0], atol=1e-6)
    # on its own training data the student is closer to the teacher than no impulse is
    from controllers.nmpc import FamilyNMPC

    teacher = FamilyNMPC(env)
    errs, zeros = [], []
    for _ in range(15):
        a, _ = teacher.predict(obs)
        errs.append(np.abs(loaded.predict(obs)[0] - a).mean())
        zeros.append(np.abs(a).mean())
        obs, *_ = env.step(a)
    assert np.mean(errs) < np.mean(zeros)


def test_bad_rl_input_gives_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="algo"):
        train("dqn", "lunar_gym/L2Halo-v0", 10, tmp_path)
    with pytest.raises(ValueError, match="unknown env"):
        train("sac", "lunar_gym/Nowhere-v0", 10, tmp_path)
    with pytest.raises(ValueError, match="steps"):
        train("sac", "lunar_gym/L2Halo-v0", 0, tmp_path)
    with pytest.raises(FileNotFoundError):
        load_policy(str(tmp_path / "missing.zip"), gym.make("lunar_gym/L2Halo-v0"))
    # a checkpoint for another env's spaces
    out = tmp_path / "ppo"
    train("ppo", "lunar_gym/L2Halo-v0", 64, out, n_envs=1, progress=False, env_kwargs=FAST,
          n_steps=32, batch_size=32)  # fmt: skip
    other = gym.make("lunar_gym/L2Halo-v0", estimate_bias=True)  # 22 observation entries
    with pytest.raises(ValueError, match="trained for observations"):
        load_policy(str(out / "best.zip"), other)
