"""The RL pipeline: training (every algorithm, resume, budgets, normaliser round trip), the numpy
export of trained actors, residual policies, distillation, shipped policies and bad input."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("torch")

import lunar_gym  # noqa: F401,E402
from controllers.learned import SB3Policy  # noqa: E402
from controllers.mlp import from_sb3  # noqa: E402
from controllers.residual import ResidualPolicy, ResidualWrapper, combine  # noqa: E402
from controllers.rl import distill, read_evaluations, train  # noqa: E402
from controllers.specs import make_policy  # noqa: E402
from lunar_gym.cli import _factory, main  # noqa: E402
from lunar_gym.rollout import rollout  # noqa: E402

FAST = {"revolutions": 1.0}
ENV = "lunar_gym/L2Halo-v0"


def _small(algo):
    if algo == "ppo":
        return {"n_steps": 64, "batch_size": 64}
    return {"learning_starts": 50, "buffer_size": 2_000, "batch_size": 64}


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_each_algorithm_trains_resumes_exports_and_is_evaluated(algo, tmp_path, capsys):
    out = tmp_path / algo
    n_envs = 2 if algo == "ppo" else 1
    model = train(algo, ENV, out, steps=256, n_envs=n_envs, eval_freq=128, eval_episodes=1,
                  progress=False, env_kwargs=FAST, algo_kwargs=_small(algo))  # fmt: skip
    assert model.num_timesteps >= 256
    for name in ("best.zip", "best.npz", "last.zip", "evaluations.csv", "run.json"):
        assert (out / name).exists(), name
    rows = read_evaluations(out / "evaluations.csv")
    assert [r["steps"] for r in rows] == sorted(r["steps"] for r in rows) and rows[-1]["wall_s"] > 0
    resumed = train(algo, ENV, out, steps=384, n_envs=n_envs, eval_freq=128, eval_episodes=1,
                    progress=False, env_kwargs=FAST)  # fmt: skip
    assert 384 <= resumed.num_timesteps < 384 + 256  # continued, not restarted
    assert len(read_evaluations(out / "evaluations.csv")) > len(rows)
    # the numpy export flies as Stable-Baselines3's own deterministic predict does
    env = gym.make(ENV, **FAST)
    obs = np.stack([env.reset(seed=s)[0] for s in range(8)])
    want, _ = resumed.predict(obs, deterministic=True)
    assert np.allclose(from_sb3(resumed)(obs), want, atol=2e-6)
    js = tmp_path / "eval.json"
    assert main(["evaluate", "--env", ENV, "--episodes", "2", "--revs", "1", "--seed", "7",
                 "--policy", "nmpc:fixed_chi", "--policy", "zero", "--policy", str(out / "best.zip"),
                 "--policy", str(out / "best.npz"), "--json", str(js),
                 "--plot", str(tmp_path / "eval.png")]) == 0  # fmt: skip
    got = json.loads(js.read_text())
    assert [r["policy"] for r in got] == [
        "nmpc:fixed_chi", "zero", str(out / "best.zip"), str(out / "best.npz")
    ]  # fmt: skip
    for r in got:
        assert {"policy", "episodes", "success_rate", "dv_per_rev_mps", "distance_mean_km",
                "distance_max_km", "compute_ms_per_action", "revolutions_mean"} <= set(r)  # fmt: skip
    assert got[0]["success_rate"] == 1.0
    assert got[2]["dv_per_rev_mps"] == got[3]["dv_per_rev_mps"]  # the checkpoint flies its export
    assert "seeds 7..8" in capsys.readouterr().out


def test_a_normalised_run_keeps_each_checkpoints_own_normaliser(tmp_path):
    out = tmp_path / "norm"
    train("sac", ENV, out, steps=300, eval_freq=100, eval_episodes=1, progress=False,
          env_kwargs=FAST, algo_kwargs=_small("sac"), normalize=True)  # fmt: skip
    for name in ("best_vecnormalize.pkl", "last_vecnormalize.pkl"):
        assert (out / name).exists(), name
    env = gym.make(ENV, **FAST)
    obs, _ = env.reset(seed=3)
    # best.zip with its own normaliser equals best.npz, which folds that normaliser in
    a, _ = SB3Policy(out / "best.zip", env).predict(obs)
    b, _ = make_policy(str(out / "best.npz"), env).predict(obs)
    assert np.array_equal(a, b)


def test_the_time_budget_stops_training(tmp_path):
    out = tmp_path / "budget"
    model = train("sac", ENV, out, minutes=0.05, eval_freq=10_000, progress=False,
                  env_kwargs=FAST, algo_kwargs=_small("sac"))  # fmt: skip
    wall = json.loads((out / "run.json").read_text())["wall_s"]
    assert 0 < model.num_timesteps < 10_000 and wall < 60


def test_a_zero_correction_flies_the_base_bit_for_bit():
    env = gym.make(ENV, **FAST)

    class Zero:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros(np.shape(obs)[:-1] + (3,), np.float32), state

        def reset(self):
            pass

    base = make_policy("nmpc:fixed_chi", env)
    plain = rollout(env, base, seed=4)
    combined = rollout(env, ResidualPolicy(make_policy("nmpc:fixed_chi", env), Zero()), seed=4)
    assert np.array_equal(plain.truth, combined.truth)
    assert np.array_equal(plain.impulses_mps, combined.impulses_mps)
    wrapped = ResidualWrapper(gym.make(ENV, **FAST), make_policy("nmpc:fixed_chi", env))
    obs, info = wrapped.reset(seed=4)
    assert obs.shape == (22,) and np.array_equal(obs[-3:], info["base_action"])
    states = [info["true_state"]]
    done = False
    while not done:
        obs, _, term, trunc, info = wrapped.step(np.zeros(3, np.float32))
        states.append(info["true_state"])
        done = term or trunc
    assert np.array_equal(np.array(states), plain.truth)


class _Zero:
    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.zeros(np.shape(obs)[:-1] + (3,), np.float32), state

    def reset(self):
        pass


def test_a_zero_correction_of_floquet_control_with_its_coordinates_flies_it_bit_for_bit():
    from controllers.observations import FloquetCoordinates, StackedPolicy

    env = gym.make(ENV, **FAST)
    plain = rollout(env, make_policy("floquet", env), seed=5)
    assert plain.impulses_mps.any()  # it fires
    features = FloquetCoordinates(env)
    combined = ResidualPolicy(make_policy("floquet", env), StackedPolicy(_Zero(), 3), 0.25,
                              features)  # fmt: skip
    again = rollout(env, combined, seed=5)
    assert np.array_equal(plain.truth, again.truth)
    assert np.array_equal(plain.impulses_mps, again.impulses_mps)
    wrapped = ResidualWrapper(gym.make(ENV, **FAST), make_policy("floquet", env), 0.25, features)
    obs, info = wrapped.reset(seed=5)
    assert obs.shape == (19 + 9 + 3,) and np.array_equal(obs[-3:], info["base_action"])
    states, done = [info["true_state"]], False
    while not done:
        obs, _, term, trunc, info = wrapped.step(np.zeros(3, np.float32))
        states.append(info["true_state"])
        done = term or trunc
    assert np.array_equal(np.array(states), plain.truth)


def test_the_floquet_entries_are_floquet_controls_coordinates():
    from controllers.observations import FLOQUET_ENTRIES, FloquetCoordinates, learner_layout

    env = gym.make(ENV, **FAST)
    u = env.unwrapped
    control = make_policy("floquet,centre_fraction=100", env)  # no separate centre impulse
    features = FloquetCoordinates(env)
    lay = learner_layout(u.observation_layout, True, True)
    assert list(lay)[-len(FLOQUET_ENTRIES) - 1 :] == [e[0] for e in FLOQUET_ENTRIES] + [
        "base_action"
    ]
    assert lay["position"] == u.observation_layout["position"] and lay["base_action"].stop == 31
    obs, _ = env.reset(seed=2)
    for _ in range(6):
        f = features(obs)
        action, _ = control.predict(obs)
        info = control.last_info[0]
        at = {name: f[sl.start - 19: sl.stop - 19] for name, sl in lay.items() if sl.start >= 19
              and name != "base_action"}  # fmt: skip
        assert np.isclose(at["floquet_unstable"][0] * u.config.dv_max_mps, info["beta_mps"],
                          rtol=1e-5, atol=1e-9)  # fmt: skip
        assert np.isclose(at["floquet_centre_distance"][0] * u.config.tube_radius_km,
                          info["rest_km"], rtol=1e-5)  # fmt: skip
        assert 0.0 < at["floquet_lever"][0] <= 1.0 + 1e-9
        assert features(np.stack([obs, obs])).shape == (2, 9)
        obs, *_ = env.step(action)


def test_a_learner_with_floquet_entries_and_frames_flies_in_numpy_as_it_trained(tmp_path):
    """A residual PPO on Floquet-mode control seeing the Floquet entries and 3 frames: its numpy
    network, composed from the plain env's observations, acts as the torch model on the wrapped
    env; the .npz and the .zip load through make_policy; a resume must keep the observation."""
    from controllers.observations import StackedPolicy
    from controllers.rl import _make_env

    out = tmp_path / "fs"
    observation = {"floquet": True, "frames": 3}
    model = train("ppo", ENV, out, steps=64, n_envs=1, eval_freq=64, eval_episodes=1,
                  progress=False, env_kwargs=FAST, residual="floquet", observation=observation,
                  algo_kwargs={"n_steps": 32, "batch_size": 32})  # fmt: skip
    run = json.loads((out / "run.json").read_text())
    assert run["observation"] == observation and run["residual"]["base"] == "floquet"
    env = gym.make(ENV, **FAST)
    policy = make_policy(str(out / "best.npz"), env)
    assert isinstance(policy, ResidualPolicy) and isinstance(policy.correction, StackedPolicy)
    assert isinstance(make_policy(str(out / "best.zip"), env), SB3Policy)
    model = type(model).load(out / "best.zip")  # the checkpoint best.npz was exported from
    trained = _make_env(ENV, FAST, run["residual"], observation)
    x, info = trained.reset(seed=9)
    obs, _ = env.reset(seed=9)
    policy.reset()
    for k in range(8):
        want, _ = model.predict(x, deterministic=True)
        applied = combine(info["base_action"], want, 0.25)  # what the wrapper applies
        got, _ = policy.predict(obs, episode_start=np.array([k == 0]))
        assert np.allclose(got, applied, atol=2e-6)
        x, _, _, _, info = trained.step(want)
        obs, *_ = env.step(applied)
    with pytest.raises(ValueError, match="learner observation"):
        train("ppo", ENV, out, steps=128, n_envs=1, progress=False, env_kwargs=FAST,
              residual="floquet", observation={"floquet": True})  # fmt: skip


def test_residual_training_and_its_network_bring_their_base(tmp_path):
    out = tmp_path / "res"
    train("sac", ENV, out, steps=120, eval_freq=60, eval_episodes=1, progress=False,
          env_kwargs=FAST, algo_kwargs=_small("sac"), residual="zero", residual_scale=0.1)  # fmt: skip
    env = gym.make(ENV, **FAST)
    policy = make_policy(str(out / "best.npz"), env)
    assert isinstance(policy, ResidualPolicy) and policy.scale == 0.1
    action, _ = policy.predict(env.reset(seed=0)[0])
    assert action.shape == (3,) and np.all(np.abs(action) <= 0.1 + 1e-7)  # a zero base
    checkpoint = make_policy(str(out / "best.zip"), env)
    assert isinstance(checkpoint, SB3Policy) and checkpoint.residual["base"] == "zero"
    assert checkpoint.predict(env.reset(seed=0)[0])[0].shape == (3,)
    with pytest.raises(ValueError, match="correction of 'zero'"):
        SB3Policy(out / "best.zip", env)  # a residual checkpoint without its base


def test_distilled_policy_imitates_the_nmpc(tmp_path):
    student, report = distill(ENV, _factory("fixed_chi"), tmp_path, iterations=2, episodes=2,
                              epochs=120, env_kwargs=FAST)  # fmt: skip
    assert 2 * 20 < report.samples <= 2 * 2 * 20 and np.isfinite(report.train_loss)  # DAgger adds
    env = gym.make(ENV, **FAST)
    loaded = make_policy(str(tmp_path / "distilled.npz"), env)
    obs, _ = env.reset(seed=0)
    assert np.array_equal(loaded.predict(obs)[0], student.predict(obs)[0])
    batch = np.stack([obs] * 5)
    assert loaded.predict(batch)[0].shape == (5, 3)
    # on its own training data the student is closer to the teacher than no impulse is
    teacher = make_policy("nmpc:fixed_chi", env)
    errs, zeros = [], []
    for _ in range(15):
        a, _ = teacher.predict(obs)
        errs.append(np.abs(loaded.predict(obs)[0] - a).mean())
        zeros.append(np.abs(a).mean())
        obs, *_ = env.step(a)
    assert np.mean(errs) < np.mean(zeros)


def test_plot_training_draws_groups_of_runs(tmp_path):
    for seed in (0, 1):
        train("sac", ENV, tmp_path / f"s{seed}", steps=120, seed=seed, eval_freq=60,
              eval_episodes=1, progress=False, env_kwargs=FAST, algo_kwargs=_small("sac"))  # fmt: skip
    ref = tmp_path / "ref.json"
    ref.write_text(json.dumps([{"policy": "nmpc", "success_rate": 1.0, "dv_per_rev_mps": 0.9}]))
    png = tmp_path / "curves.png"
    assert main(["plot-training", str(tmp_path / "s0"), str(tmp_path / "s1"), "--reference",
                 str(ref), "--out", str(png)]) == 0  # fmt: skip
    assert png.stat().st_size > 10_000


def test_bad_rl_input_gives_clear_errors(tmp_path, capsys):
    with pytest.raises(ValueError, match="algo"):
        train("dqn", ENV, tmp_path, steps=10)
    with pytest.raises(ValueError, match="unknown env"):
        train("sac", "lunar_gym/Nowhere-v0", tmp_path, steps=10)
    with pytest.raises(ValueError, match="steps"):
        train("sac", ENV, tmp_path, steps=0)
    with pytest.raises(ValueError, match="steps"):
        train("sac", ENV, tmp_path)  # no budget at all
    with pytest.raises(ValueError, match="sac argument must be one of .*learning_rate"):
        train("sac", ENV, tmp_path, steps=10, algo_kwargs={"learnin_rate": 1e-3})
    with pytest.raises(ValueError, match="dv_max_mps"):
        train("sac", ENV, tmp_path, steps=10, env_kwargs={"dv_max_mps": -1})
    with pytest.raises(ValueError, match="policy"):
        train("sac", ENV, tmp_path, steps=10, residual="nmpc:nonsense")
    with pytest.raises(FileNotFoundError):
        make_policy(str(tmp_path / "missing.zip"), gym.make(ENV))
    assert main(["train", "--algo", "sac", "--env", ENV, "--steps", "10", "--out",
                 str(tmp_path / "x"), "--algo-arg", "gama=0.9"]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "'gama'" in err and "learning_rate" in err
    # a checkpoint for another env's spaces
    out = tmp_path / "ppo"
    train("ppo", ENV, out, steps=64, n_envs=1, progress=False, env_kwargs=FAST,
          algo_kwargs={"n_steps": 32, "batch_size": 32})  # fmt: skip
    with pytest.raises(ValueError, match="other env arguments"):  # a resume must not mix rewards
        train("ppo", ENV, out, steps=128, n_envs=1, progress=False,
              env_kwargs={**FAST, "dv_scale_mps": 0.1})  # fmt: skip
    other = gym.make(ENV, estimate_bias=True)  # 22 observation entries
    for path in (out / "best.zip", out / "best.npz"):
        with pytest.raises(ValueError, match="trained for observations"):
            make_policy(str(path), other)


def test_train_settings_are_checked_when_made_and_keywords_are_their_fields(tmp_path):
    from controllers.rl import TrainSettings
    from lunar_gym.validation import ParameterError

    s = TrainSettings(steps=64, n_envs=1, progress=False, env_kwargs=FAST,
                      algo_kwargs={"n_steps": 32, "batch_size": 32})  # fmt: skip
    assert s == TrainSettings(**{f: getattr(s, f) for f in s.__dataclass_fields__})
    assert TrainSettings(minutes=1).env_kwargs == {} and TrainSettings(minutes=1).steps is None
    bad = [({}, "steps"), ({"steps": 0}, "steps"), ({"minutes": -1.0}, "minutes"),
           ({"steps": 9, "eval_freq": 0}, "eval_freq"), ({"steps": 9, "n_envs": 1.5}, "n_envs"),
           ({"steps": 9, "residual_scale": 0.0}, "residual_scale"),
           ({"steps": 9, "normalize": 1}, "normalize"), ({"steps": 9, "seed": -1}, "seed")]  # fmt: skip
    for kw, name in bad:
        with pytest.raises(ParameterError) as err:
            TrainSettings(**kw)
        assert err.value.parameter == name
    with pytest.raises(TypeError):
        train("ppo", ENV, tmp_path, stepz=10)
    out = tmp_path / "settings"
    train("ppo", ENV, out, s, eval_episodes=1, eval_freq=32)  # keywords replace fields
    run = json.loads((out / "run.json").read_text())
    assert run["eval_episodes"] == 1 and run["steps"] >= 64 and run["n_envs"] == 1
    assert len(read_evaluations(out / "evaluations.csv")) >= 2


SHIPPED = ["lunar_gym/L2Halo-v0", "lunar_gym/L2NRHO-v0", "lunar_gym/L1Lyapunov-v0"]


@pytest.mark.parametrize("env_id", SHIPPED)
def test_the_shipped_policies_load_and_fly(env_id, tmp_path):
    """Both shipped policies of each env load from the package (``pretrained``,
    ``pretrained:residual``); the from-scratch one keeps a revolution in the tube, and
    ``evaluate --seed --json`` writes a row per policy with the keys of every row."""
    from controllers.learned import POLICIES_DIR, shipped_file

    manifest = json.loads((POLICIES_DIR / "manifest.json").read_text())
    env = gym.make(env_id, revolutions=1.0)
    for kind in ("scratch", "residual"):
        path = shipped_file(env, kind)
        assert path.is_file() and manifest[env_id][kind]["file"] == path.name
    scratch = make_policy("pretrained", env)
    r = rollout(env, scratch, seed=1000)
    assert r.summary["success"], r.summary
    residual = make_policy("pretrained:residual", env)
    assert isinstance(residual, ResidualPolicy)
    obs, _ = env.reset(seed=1000)
    action, _ = residual.predict(obs)
    assert action.shape == (3,) and np.all(np.abs(action) <= 1.0)
    out = tmp_path / "eval.json"
    specs = ["pretrained", "pretrained:residual", "nmpc:fixed_chi", "floquet"]
    assert main(["evaluate", "--env", env_id, "--episodes", "1", "--seed", "1000", "--revs", "0.5",
                 *[a for p in specs for a in ("--policy", p)], "--json", str(out)]) == 0  # fmt: skip
    rows = json.loads(out.read_text())
    assert [row["policy"] for row in rows] == specs
    assert len({frozenset(row) for row in rows}) == 1
