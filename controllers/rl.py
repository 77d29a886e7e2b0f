"""Learned comparators: Stable-Baselines3 agents, residual agents, NMPC-distilled networks.

Every policy here follows the protocol of :mod:`controllers.base`, so the NMPC, the zero policy and
learned agents are evaluated by the same code on the same seeds (``lunar-gym evaluate``). Trained
and distilled networks run in numpy (:mod:`controllers.mlp`): torch is needed to train them, not to
fly them.

Training (:func:`train`)
------------------------
``algo`` is ``ppo``, ``sac`` or ``td3`` with the defaults of :mod:`controllers.hyperparams` for the
env (``algo_kwargs`` override them; unknown names fail at once). ``residual`` names a base policy
(see :mod:`controllers.specs`, e.g. ``nmpc:fixed_chi``): the agent then learns a correction to it
(:mod:`controllers.residual`). Training stops after ``steps`` env steps in total or ``minutes`` of
wall time in this run, whichever comes first. Every ``eval_freq`` steps the current policy flies
``eval_episodes`` episodes on held-out seeds (``EVAL_SEED0 + i``, never used in training) through
:func:`lunar_gym.experiments.evaluate_policy`; a row goes to ``OUT/evaluations.csv`` (env steps,
wall time, success rate, dV per revolution, mean distance, episode length, return), and the best
policy so far (by success rate, then return) is kept as ``OUT/best.zip`` and, exported, as
``OUT/best.npz``. ``OUT/last.zip`` (with the replay buffer of off-policy algorithms) is written
every ``save_freq`` steps and at the end; a run with the same ``OUT`` resumes from it (it must
have the same algorithm, residual, env and env arguments: the best checkpoint is chosen by return,
and returns under another reward do not compare; a new ``OUT`` starts afresh). A
normaliser, when the defaults ask for one, is saved beside each checkpoint (``best_vecnormalize.pkl``
next to ``best.zip``), so every checkpoint is evaluated with its own. ``OUT/run.json`` records the
settings. ``lunar-gym plot-training RUN...`` draws the learning curves.

Distillation (:func:`distill`)
------------------------------
Approximate MPC by behaviour cloning with DAgger: iteration 0 flies the NMPC (the teacher) and
records (observation, teacher action); every later iteration flies the student with the teacher
taking over with probability beta (halved each iteration), while the teacher labels every visited
observation (it keeps its warm start along the flown trajectory); the student, an MLP with tanh
output on normalised observations, is refitted on the aggregate and saved as ``OUT/distilled.npz``.
"""

from __future__ import annotations

import csv
import inspect
import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers import mlp
from controllers.hyperparams import HYPERPARAMS, hyperparams
from controllers.learned import ALGOS, NetworkPolicy, algo_class, normaliser_path
from controllers.residual import DEFAULT_SCALE, ResidualPolicy, ResidualWrapper
from lunar_gym.envs import resolve_env_id
from lunar_gym.experiments import evaluate_policy
from lunar_gym.validation import (
    ParameterError,
    check_flag,
    check_integer,
    check_number,
)

__all__ = ["EVAL_SEED0", "EVAL_COLUMNS", "distill", "read_evaluations", "train"]

log = logging.getLogger(__name__)

if set(ALGOS) != set(HYPERPARAMS):  # pragma: no cover - a guard for whoever adds an algorithm
    raise ImportError("controllers.hyperparams and controllers.learned name different algorithms")
EVAL_SEED0 = 1_000_000  # held-out seeds for evaluation during training
EVAL_COLUMNS = (
    "steps", "wall_s", "success_rate", "dv_per_rev_mps", "distance_mean_km", "episode_steps_mean",
    "return_mean",
)  # fmt: skip


def _check_algo_kwargs(algo: str, kwargs: dict) -> dict:
    """``kwargs`` if every name is an argument of the algorithm's constructor."""
    params = inspect.signature(algo_class(algo).__init__).parameters
    valid = sorted(k for k in params if k not in ("self", "policy", "env"))
    for key in kwargs:
        if key not in valid:
            raise ParameterError(f"{algo} argument", key, "one of " + ", ".join(valid))
    return kwargs


# ---------------------------------------------------------------------------------- training
def _make_env(env_id, env_kwargs, residual):
    import gymnasium as gym

    env = gym.make(env_id, **env_kwargs)
    if residual is not None:
        from controllers.specs import make_policy

        env = ResidualWrapper(env, make_policy(residual["base"], env), residual["scale"])
    return env


def _vec_env(env_id, n, seed, env_kwargs, residual):
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    def make(i):
        def thunk():
            env = Monitor(_make_env(env_id, env_kwargs, residual))
            env.reset(seed=seed + i)
            return env

        return thunk

    venv = DummyVecEnv([make(i) for i in range(n)])
    venv.seed(seed)
    return venv


def _save(model, venv, out: Path, stem: str, buffer: bool):
    from stable_baselines3.common.vec_env import VecNormalize

    model.save(str(out / f"{stem}.zip"))
    if isinstance(venv, VecNormalize):
        venv.save(str(normaliser_path(out / f"{stem}.zip")))
    if buffer and hasattr(model, "save_replay_buffer"):
        model.save_replay_buffer(str(out / "replay_buffer.pkl"))


def read_evaluations(path) -> list[dict]:
    """The rows of a run's ``evaluations.csv`` (numbers)."""
    with Path(path).open(newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def train(
    algo: str,
    env_id: str,
    out,
    steps: int | None = None,
    minutes: float | None = None,
    n_envs: int | None = None,
    seed: int = 0,
    env_kwargs: dict | None = None,
    algo_kwargs: dict | None = None,
    residual: str | None = None,
    residual_scale: float = DEFAULT_SCALE,
    eval_episodes: int = 10,
    eval_freq: int = 5_000,
    save_freq: int = 20_000,
    threads: int = 1,
    normalize: bool | None = None,
    tensorboard=None,
    progress: bool | None = None,
):
    """Train (or resume) an agent; returns the model. See the module docstring for ``out``.

    Parameters
    ----------
    algo : str
        ``ppo``, ``sac`` or ``td3``.
    env_id : str
        A registered env id (``L2Halo-v0`` or ``lunar_gym/L2Halo-v0``).
    out : path
        The run's folder (created; a run already there is resumed).
    steps, minutes : optional
        Stop after this many env steps in total (over resumes) or this many minutes of wall time
        in this call; at least one of them.
    n_envs : int, optional
        Parallel envs (default: the algorithm's, :mod:`controllers.hyperparams`).
    seed : int
        Training seed (networks, env seeds ``seed + i``).
    env_kwargs, algo_kwargs : dict, optional
        Env arguments (for training and evaluation alike) and algorithm arguments over the
        defaults.
    residual : str, optional
        A base policy (``nmpc:fixed_chi``...): learn a correction of it, ``residual_scale`` times
        the env's impulse limit at most.
    eval_episodes, eval_freq, save_freq : int
        Evaluation episodes, and the env steps between evaluations and between saves.
    threads : int
        torch threads (1: several runs can share the machine's cores).
    normalize : bool, optional
        Normalise observations by running statistics (default: the defaults' ``normalize``).
    """
    import sys

    import gymnasium as gym
    import torch

    cls = algo_class(algo)
    env_id = resolve_env_id(env_id)
    if steps is None and minutes is None:
        raise ParameterError("steps", None, "given, or minutes given (a budget is needed)")
    steps = check_integer(steps, "steps", 1) if steps is not None else None
    minutes = check_number(minutes, "minutes", 0, lo_open=True) if minutes is not None else None
    config = hyperparams(algo, env_id)
    n_envs = check_integer(config["n_envs"] if n_envs is None else n_envs, "n_envs", 1)
    check_integer(eval_episodes, "eval_episodes", 1)
    check_integer(eval_freq, "eval_freq", 1)
    check_integer(save_freq, "save_freq", 1)
    kwargs = {**config["kwargs"], **_check_algo_kwargs(algo, dict(algo_kwargs or {}))}
    env_kwargs = dict(env_kwargs or {})
    eval_env = gym.make(env_id, **env_kwargs)  # fails here, clearly, on a bad env argument
    res = eval_base = None
    if residual is not None:
        from controllers.specs import make_policy

        eval_base = make_policy(residual, eval_env)  # fails here on a base that does not exist
        res = {"base": residual, "scale": check_number(residual_scale, "residual_scale", 0,
                                                       lo_open=True)}  # fmt: skip
    if tensorboard is not None:
        try:
            import tensorboard as _  # noqa: F401
        except ImportError:
            raise RuntimeError("--tensorboard needs the tensorboard package") from None
    torch.set_num_threads(check_integer(threads, "threads", 1))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList
    from stable_baselines3.common.vec_env import VecNormalize

    venv = _vec_env(env_id, n_envs, seed, env_kwargs, res)
    last, run_path = out / "last.zip", out / "run.json"
    history = json.loads(run_path.read_text()) if run_path.exists() else {}
    if last.exists():
        if history.get("algo") not in (None, algo) or history.get("residual") != res:
            raise ValueError(
                f"{out} holds a run of another algorithm or residual; pick a new --out"
            )
        if "env" in history and (
            history["env"] != env_id
            or history.get("env_kwargs") != json.loads(json.dumps(env_kwargs))
        ):
            # the best checkpoint is the one of the highest return, and returns measured with
            # other env arguments (another reward, say) are not comparable with this run's
            raise ValueError(
                f"{out} holds a run with another env or other env arguments "
                f"({history['env']}, {history.get('env_kwargs')}); pick a new --out"
            )
        norm = normaliser_path(last)
        if norm.exists():
            venv = VecNormalize.load(str(norm), venv)
        model = cls.load(str(last), env=venv, tensorboard_log=tensorboard)
        buffer = out / "replay_buffer.pkl"
        if hasattr(model, "load_replay_buffer") and buffer.exists():
            model.load_replay_buffer(str(buffer))
        log.info("resuming %s from %s at %d steps", algo, last, model.num_timesteps)
    else:
        if config["normalize"] if normalize is None else check_flag(normalize, "normalize"):
            venv = VecNormalize(venv, norm_obs=True, norm_reward=False, gamma=kwargs["gamma"])
        built = dict(kwargs)
        if isinstance(built.get("action_noise"), (int, float)):  # a sigma: Gaussian noise
            from stable_baselines3.common.noise import NormalActionNoise

            sigma = check_number(built["action_noise"], "action_noise", 0, lo_open=True)
            built["action_noise"] = NormalActionNoise(np.zeros(3), np.full(3, sigma))
        model = cls("MlpPolicy", venv, seed=seed, verbose=0, tensorboard_log=tensorboard, **built)
    wall0 = float(history.get("wall_s", 0.0))
    best = tuple(history.get("best", (-1.0, -math.inf)))
    history.update({
        "algo": algo, "env": env_id, "env_kwargs": env_kwargs, "algo_kwargs": kwargs,
        "n_envs": n_envs, "seed": seed, "residual": res, "eval_seed0": EVAL_SEED0,
        "eval_episodes": eval_episodes,
    })  # fmt: skip
    evaluations = out / "evaluations.csv"
    t0 = time.perf_counter()
    state = {"best": best, "next_eval": model.num_timesteps + eval_freq, "last_eval": -1}

    def network():
        rms = venv.obs_rms if isinstance(venv, VecNormalize) else None
        clip = venv.clip_obs if isinstance(venv, VecNormalize) else np.inf
        meta = {"env": env_id, "env_kwargs": env_kwargs, "steps": int(model.num_timesteps),
                "residual": res, "seed": seed}  # fmt: skip
        return mlp.from_sb3(model, rms, clip, **meta)

    def evaluate():
        net = network()
        policy = NetworkPolicy(net)
        if res is not None:
            policy = ResidualPolicy(eval_base, policy, res["scale"])
        seeds = range(EVAL_SEED0, EVAL_SEED0 + eval_episodes)
        row, _ = evaluate_policy(eval_env, policy, seeds)
        state["last_eval"] = int(model.num_timesteps)
        row = {"steps": int(model.num_timesteps), "wall_s": wall0 + time.perf_counter() - t0,
               **{k: row[k] for k in EVAL_COLUMNS[2:]}}  # fmt: skip
        new = not evaluations.exists()
        with evaluations.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=EVAL_COLUMNS)
            if new:
                w.writeheader()
            w.writerow(row)
        score = (row["success_rate"], row["return_mean"])
        if score > state["best"]:
            state["best"] = score
            _save(model, venv, out, "best", buffer=False)
            net.save(out / "best.npz")
        log.info("%s at %d steps: %s", algo, model.num_timesteps, row)

    class Loop(BaseCallback):
        """Evaluation, saving and the time budget, every step of every env."""

        def _on_step(self):
            n = model.num_timesteps
            if n >= state["next_eval"]:
                state["next_eval"] = n + eval_freq
                evaluate()
            if self.n_calls % max(save_freq // n_envs, 1) == 0:
                _save(model, venv, out, "last", buffer=True)
            return minutes is None or time.perf_counter() - t0 < 60.0 * minutes

    target = steps if steps is not None else 10**12
    remaining = target - int(model.num_timesteps)
    if remaining > 0:
        enabled = sys.stderr.isatty() if progress is None else progress
        callbacks = [Loop(), _progress_callback(steps, int(model.num_timesteps), enabled)]
        model.learn(remaining, callback=CallbackList(callbacks), reset_num_timesteps=False)
    if state["last_eval"] != model.num_timesteps:
        evaluate()  # the policy as training left it
    _save(model, venv, out, "last", buffer=True)
    history.update({"steps": int(model.num_timesteps), "wall_s": wall0 + time.perf_counter() - t0,
                    "best": list(state["best"])})  # fmt: skip
    run_path.write_text(json.dumps(history, indent=1))
    venv.close()
    return model


def _progress_callback(total, initial, enabled):
    """A tqdm bar over the training steps, as an SB3 callback (SB3's own bar needs ``rich``)."""
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm.auto import tqdm

    class Bar(BaseCallback):
        def _on_training_start(self):
            self.bar = tqdm(total=total, initial=initial, unit="step", disable=not enabled)

        def _on_step(self):
            self.bar.update(self.training_env.num_envs)
            return True

        def _on_training_end(self):
            self.bar.close()

    return Bar()


# ---------------------------------------------------------------------------------- distillation
@dataclass
class DistillReport:
    iterations: int
    samples: int
    train_loss: float
    wall_s: float


def _student(n_obs: int, n_act: int, hidden):
    import torch

    layers, width = [], n_obs
    for h in hidden:
        layers += [torch.nn.Linear(width, h), torch.nn.Tanh()]
        width = h
    layers += [torch.nn.Linear(width, n_act)]  # tanh applied by the network's output map
    return torch.nn.Sequential(*layers)


def _fit(net, obs, act, epochs, seed):
    import torch

    torch.manual_seed(seed)
    x, y = torch.from_numpy(obs), torch.from_numpy(act)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    n, batch = len(x), 256
    gen = torch.Generator().manual_seed(seed)
    loss = torch.tensor(math.nan)
    net.train()
    for _ in range(epochs):
        perm = torch.randperm(n, generator=gen)
        for i in range(0, n, batch):
            idx = perm[i : i + batch]
            loss = torch.mean((torch.tanh(net(x[idx])) - y[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
    net.eval()
    return float(loss.detach())


def _as_network(net, mean, std, **metadata) -> mlp.MLP:
    w, b, a = mlp.torch_layers(net)
    return mlp.MLP(w, b, a, "tanh", mean, std, np.inf, {"algo": "distilled", **metadata})


def distill(env_id: str, teacher_factory, out, iterations: int = 6, episodes: int = 10,
            epochs: int = 30, seed: int = 0, env_kwargs: dict | None = None,
            hidden=(128, 128)):  # fmt: skip
    """DAgger from the NMPC (see the module docstring); returns (student policy, report)."""
    import gymnasium as gym

    env_id = resolve_env_id(env_id)
    for name, value in (("iterations", iterations), ("episodes", episodes), ("epochs", epochs)):
        check_integer(value, name, 1)
    env = gym.make(env_id, **(env_kwargs or {}))
    teacher = teacher_factory(env)
    rng = np.random.default_rng(seed)
    obs_all, act_all = [], []
    student, net, mean, std = None, None, None, None
    t0 = time.perf_counter()
    loss = math.nan
    for it in range(iterations):
        beta = 1.0 if it == 0 else 0.5**it
        for ep in range(episodes):
            obs, _ = env.reset(seed=seed + it * episodes + ep)
            teacher.reset()
            done = False
            while not done:
                label, _ = teacher.predict(obs)
                obs_all.append(np.asarray(obs, dtype=np.float32))
                act_all.append(np.asarray(label, dtype=np.float32))
                act = label if student is None or rng.random() < beta else student.predict(obs)[0]
                obs, _, terminated, truncated, _ = env.step(act)
                done = terminated or truncated
        x, y = np.stack(obs_all), np.stack(act_all)
        if net is None:
            mean, std = x.mean(0), x.std(0) + 1e-6
            net = _student(x.shape[1], y.shape[1], tuple(hidden))
        loss = _fit(net, ((x - mean) / std).astype(np.float32), y, epochs, seed + it)
        student = NetworkPolicy(_as_network(net, mean, std, env=env_id))
        log.info("DAgger iteration %d: %d samples, loss %.3g", it, len(x), loss)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    student.network.save(out / "distilled.npz")
    return student, DistillReport(iterations, len(obs_all), loss, time.perf_counter() - t0)
