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
(:mod:`controllers.residual`; ``floquet`` for a correction of Floquet-mode control). ``observation``
adds to what the learner sees (:mod:`controllers.observations`): ``{"floquet": True}`` the
deviation's Floquet coordinates, ``{"frames": K}`` its last K observations (Gymnasium's
``FrameStackObservation``); the exported network records it, and flies with the same input
(:func:`controllers.learned.compose`). Training stops after ``steps`` env steps in total or ``minutes`` of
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
:func:`distill_dataset` fits the same student on a dataset of rollouts written once
(``lunar-gym dataset``, Minari's format), with no teacher in the loop.
"""

from __future__ import annotations

import csv
import inspect
import json
import logging
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from controllers import mlp
from controllers.hyperparams import hyperparams
from controllers.learned import NetworkPolicy, algo_class, compose, normaliser_path
from controllers.observations import FloquetCoordinates, FloquetObservation, check_observation
from controllers.residual import DEFAULT_SCALE, ResidualWrapper
from lunar_gym.envs import resolve_env_id
from lunar_gym.experiments import evaluate_policy
from lunar_gym.validation import (
    ParameterError,
    check_flag,
    check_integer,
    check_number,
)

__all__ = [
    "EVAL_SEED0", "EVAL_COLUMNS", "EvaluationCallback", "ProgressBar", "TrainSettings", "distill",
    "distill_dataset", "read_evaluations", "train",
]  # fmt: skip

log = logging.getLogger(__name__)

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
def _make_env(env_id, env_kwargs, residual, observation=None):
    """The env a learner trains on: the residual wrapper (with the Floquet entries as its
    features) or the Floquet entries appended, then the last frames stacked, as ``observation``
    says."""
    import gymnasium as gym

    o = check_observation(observation)
    env = gym.make(env_id, **env_kwargs)
    features = FloquetCoordinates(env) if o["floquet"] else None
    if residual is not None:
        from controllers.specs import make_policy

        base = make_policy(residual["base"], env)
        env = ResidualWrapper(env, base, residual["scale"], features)
    elif features is not None:
        env = FloquetObservation(env, features)
    if o["frames"] > 1:
        env = gym.wrappers.FrameStackObservation(env, o["frames"])
    return env


def _vec_env(env_id, n, seed, env_kwargs, residual, observation=None):
    def make(i):
        def thunk():
            env = Monitor(_make_env(env_id, env_kwargs, residual, observation))
            env.reset(seed=seed + i)
            return env

        return thunk

    venv = DummyVecEnv([make(i) for i in range(n)])
    venv.seed(seed)
    return venv


def _save(model, venv, out: Path, stem: str, buffer: bool):
    model.save(str(out / f"{stem}.zip"))
    if isinstance(venv, VecNormalize):
        venv.save(str(normaliser_path(out / f"{stem}.zip")))
    if buffer and hasattr(model, "save_replay_buffer"):
        model.save_replay_buffer(str(out / "replay_buffer.pkl"))


def read_evaluations(path) -> list[dict]:
    """The rows of a run's ``evaluations.csv`` (numbers)."""
    with Path(path).open(newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


@dataclass(frozen=True)
class TrainSettings:
    """How :func:`train` runs, besides the algorithm, the env and the run's folder; checked when
    made (a :class:`~lunar_gym.validation.ParameterError` names the setting).

    Parameters
    ----------
    steps, minutes : optional
        The budget: stop after this many env steps in total (over resumes) or this many minutes of
        wall time in this call, whichever comes first; at least one of them.
    n_envs : int, optional
        Parallel envs (default: the algorithm's, :mod:`controllers.hyperparams`).
    seed : int
        Training seed (networks, env seeds ``seed + i``; default 0).
    env_kwargs, algo_kwargs : dict, optional
        Env arguments (for training and evaluation alike) and algorithm arguments over the
        defaults (:mod:`controllers.hyperparams`).
    residual : str, optional
        A base policy (a spec of :mod:`controllers.specs`, ``nmpc:fixed_chi``...): learn a
        correction of it, ``residual_scale`` times the env's impulse limit at most (default
        :data:`controllers.residual.DEFAULT_SCALE`).
    observation : dict, optional
        What the learner sees besides the env's observation
        (:func:`controllers.observations.check_observation`: ``{"floquet": True, "frames": 4}``;
        None: the env's observation alone).
    eval_episodes, eval_freq, save_freq : int
        Evaluation episodes (10), and the env steps between evaluations (5,000) and between saves
        of ``last.zip`` (20,000).
    threads : int
        torch threads (1: several runs can share the machine's cores).
    normalize : bool, optional
        Normalise observations by running statistics (default: the defaults' ``normalize``).
    tensorboard : path, optional
        A TensorBoard log folder (needs the tensorboard package).
    progress : bool, optional
        A progress bar (default: when stderr is a terminal).
    """

    steps: int | None = None
    minutes: float | None = None
    n_envs: int | None = None
    seed: int = 0
    env_kwargs: dict | None = None
    algo_kwargs: dict | None = None
    residual: str | None = None
    residual_scale: float = DEFAULT_SCALE
    observation: dict | None = None
    eval_episodes: int = 10
    eval_freq: int = 5_000
    save_freq: int = 20_000
    threads: int = 1
    normalize: bool | None = None
    tensorboard: str | None = None
    progress: bool | None = None

    def __post_init__(self):
        def put(name, value):  # a checked (and normalised) value into the frozen field
            object.__setattr__(self, name, value)

        if self.steps is None and self.minutes is None:
            raise ParameterError("steps", None, "given, or minutes given (a budget is needed)")
        if self.steps is not None:
            put("steps", check_integer(self.steps, "steps", 1))
        if self.minutes is not None:
            put("minutes", check_number(self.minutes, "minutes", 0, lo_open=True))
        for name in ("n_envs", "eval_episodes", "eval_freq", "save_freq", "threads"):
            if getattr(self, name) is not None:
                put(name, check_integer(getattr(self, name), name, 1))
        put("seed", check_integer(self.seed, "seed", 0))
        put("env_kwargs", dict(self.env_kwargs or {}))
        put("algo_kwargs", dict(self.algo_kwargs or {}))
        put("residual_scale", check_number(self.residual_scale, "residual_scale", 0, lo_open=True))
        put("observation", check_observation(self.observation))
        for name in ("normalize", "progress"):
            if getattr(self, name) is not None:
                put(name, check_flag(getattr(self, name), name))


def train(algo: str, env_id: str, out, settings: TrainSettings | None = None, **kwargs):
    """Train (or resume) an agent; returns the model. See the module docstring for ``out``.

    Parameters
    ----------
    algo : str
        One of :data:`controllers.learned.ALGOS` (``ppo``, ``sac``, ``td3``).
    env_id : str
        A registered env id (``L2Halo-v0`` or ``lunar_gym/L2Halo-v0``).
    out : path
        The run's folder (created; a run already there is resumed).
    settings : TrainSettings, optional
        How to run; keyword arguments are its fields (``steps=...``), and given with
        ``settings`` they replace those fields.
    """
    import torch

    if settings is None:
        settings = TrainSettings(**kwargs)
    elif kwargs:
        settings = replace(settings, **kwargs)
    s = settings
    cls = algo_class(algo)
    env_id = resolve_env_id(env_id)
    config = hyperparams(algo, env_id)
    n_envs = config["n_envs"] if s.n_envs is None else s.n_envs
    algo_kwargs = {**config["kwargs"], **_check_algo_kwargs(algo, s.algo_kwargs)}
    eval_env, residual, base = _evaluation_env(env_id, s)
    if s.tensorboard is not None:
        try:
            import tensorboard as _  # noqa: F401
        except ImportError:
            raise RuntimeError("--tensorboard needs the tensorboard package") from None
    torch.set_num_threads(s.threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    venv = _vec_env(env_id, n_envs, s.seed, s.env_kwargs, residual, s.observation)
    run_path = out / "run.json"
    history = json.loads(run_path.read_text()) if run_path.exists() else {}
    if (out / "last.zip").exists():
        _check_resumable(out, history, algo, env_id, s.env_kwargs, residual, s.observation)
        model, venv = _resume(cls, out, venv, s.tensorboard)
        log.info("resuming %s from %s at %d steps", algo, out / "last.zip", model.num_timesteps)
    else:
        model, venv = _new_model(cls, venv, config, algo_kwargs, s)
    history.update({
        "algo": algo, "env": env_id, "env_kwargs": s.env_kwargs, "algo_kwargs": algo_kwargs,
        "n_envs": n_envs, "seed": s.seed, "residual": residual, "eval_seed0": EVAL_SEED0,
        "eval_episodes": s.eval_episodes, "observation": s.observation,
    })  # fmt: skip
    loop = EvaluationCallback(
        eval_env, out, venv, base=base, residual=residual, eval_episodes=s.eval_episodes,
        eval_freq=s.eval_freq, save_freq=s.save_freq, minutes=s.minutes,
        earlier_wall_s=float(history.get("wall_s", 0.0)),
        best=tuple(history.get("best", (-1.0, -math.inf))),
        metadata={"env": env_id, "env_kwargs": s.env_kwargs, "seed": s.seed},
        observation=s.observation,
    )  # fmt: skip
    loop.init_callback(model)
    target = s.steps if s.steps is not None else 10**12
    remaining = target - int(model.num_timesteps)
    if remaining > 0:
        enabled = sys.stderr.isatty() if s.progress is None else s.progress
        bar = ProgressBar(s.steps, int(model.num_timesteps), enabled)
        model.learn(remaining, callback=CallbackList([loop, bar]), reset_num_timesteps=False)
    if loop.last_eval != model.num_timesteps:
        loop.evaluate()  # the policy as training left it
    _save(model, venv, out, "last", buffer=True)
    history.update({"steps": int(model.num_timesteps), "wall_s": loop.wall_s(),
                    "best": list(loop.best)})  # fmt: skip
    run_path.write_text(json.dumps(history, indent=1))
    venv.close()
    return model


def _evaluation_env(env_id: str, s: TrainSettings):
    """The env evaluations fly (made first: a bad env argument fails here, clearly), the run's
    residual settings (``{"base": spec, "scale": s}`` or None) and the base policy on that env
    (built now: a base that does not exist fails here)."""
    import gymnasium as gym

    eval_env = gym.make(env_id, **s.env_kwargs)
    if s.residual is None:
        return eval_env, None, None
    from controllers.specs import make_policy

    base = make_policy(s.residual, eval_env)
    return eval_env, {"base": s.residual, "scale": s.residual_scale}, base


def _check_resumable(out: Path, history: dict, algo, env_id, env_kwargs, residual,
                     observation=None) -> None:  # fmt: skip
    """Fail unless the run in ``out`` is one of the same algorithm, residual, learner observation,
    env and env arguments: the best checkpoint is the one of the highest return, and returns
    measured with other env arguments (another reward, say) are not comparable with this run's."""
    if history.get("algo") not in (None, algo) or history.get("residual") != residual:
        raise ValueError(f"{out} holds a run of another algorithm or residual; pick a new --out")
    if check_observation(history.get("observation")) != check_observation(observation):
        raise ValueError(f"{out} holds a run with another learner observation; pick a new --out")
    if "env" in history and (
        history["env"] != env_id or history.get("env_kwargs") != json.loads(json.dumps(env_kwargs))
    ):
        raise ValueError(
            f"{out} holds a run with another env or other env arguments "
            f"({history['env']}, {history.get('env_kwargs')}); pick a new --out"
        )


def _resume(cls, out: Path, venv, tensorboard):
    """The model of ``out/last.zip`` on ``venv`` (with its normaliser and replay buffer, when
    saved), and the env it trains on."""
    last = out / "last.zip"
    norm = normaliser_path(last)
    if norm.exists():
        venv = VecNormalize.load(str(norm), venv)
    model = cls.load(str(last), env=venv, tensorboard_log=tensorboard)
    buffer = out / "replay_buffer.pkl"
    if hasattr(model, "load_replay_buffer") and buffer.exists():
        model.load_replay_buffer(str(buffer))
    return model, venv


def _new_model(cls, venv, config: dict, algo_kwargs: dict, s: TrainSettings):
    """A new model of the algorithm's defaults with ``algo_kwargs`` over them, on ``venv``
    (normalised when asked), and the env it trains on."""
    if config["normalize"] if s.normalize is None else s.normalize:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=False, gamma=algo_kwargs["gamma"])
    built = dict(algo_kwargs)
    if isinstance(built.get("action_noise"), (int, float)):  # a sigma: Gaussian noise
        from stable_baselines3.common.noise import NormalActionNoise

        sigma = check_number(built["action_noise"], "action_noise", 0, lo_open=True)
        built["action_noise"] = NormalActionNoise(np.zeros(3), np.full(3, sigma))
    return _construct(cls, venv, built, s), venv


def _construct(cls, venv, built: dict, s: TrainSettings):
    """``cls("MlpPolicy", venv, **built)``. Stable-Baselines3 checks its arguments with ``assert``
    and by failing on them (``TypeError``, ``ValueError``); when it rejects one that the user gave
    (``s.algo_kwargs``), the error is a :class:`ParameterError` naming that argument (each given
    argument is tried alone over the others' defaults to find it) with the algorithm's reason."""

    def make(kwargs):
        return cls("MlpPolicy", venv, seed=s.seed, verbose=0, tensorboard_log=s.tensorboard,
                   **kwargs)  # fmt: skip

    rejected = (AssertionError, TypeError, ValueError)
    try:
        return make(built)
    except rejected as exc:
        given = s.algo_kwargs
        if isinstance(exc, ParameterError) or not given:
            raise
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        for key in given:
            try:
                make({k: v for k, v in built.items() if k not in given or k == key})
            except rejected as one:
                why = str(one).strip().splitlines()[0] if str(one).strip() else reason
                raise ParameterError(f"{cls.__name__} argument {key}", given[key],
                                     f"a value {cls.__name__} accepts", detail=why) from None  # fmt: skip
        raise ParameterError(f"{cls.__name__} arguments", given,
                             f"values {cls.__name__} accepts together", detail=reason) from None  # fmt: skip


class EvaluationCallback(BaseCallback):
    """The trainer's loop around Stable-Baselines3's: evaluations, saves and the time budget.

    Every ``eval_freq`` env steps the current policy, exported to a network
    (:func:`controllers.mlp.from_sb3`, with the normaliser of ``venv`` folded in), flies
    ``eval_episodes`` episodes of ``eval_env`` on the held-out seeds ``EVAL_SEED0 + i``; the row
    goes to ``out/evaluations.csv`` and the best policy so far (by success rate, then return) to
    ``out/best.zip`` and ``out/best.npz``. Every ``save_freq`` steps ``out/last.zip`` is saved.
    Training stops after ``minutes`` of wall time from this callback's making. :meth:`evaluate`
    also runs on its own (the trainer's last evaluation), once :meth:`init_callback` gave the
    model.

    Parameters
    ----------
    eval_env : gymnasium.Env
        The env evaluations fly (the plain env: a residual policy's base is ``base``).
    out : Path
        The run's folder.
    venv : VecEnv
        The env the model trains on (a ``VecNormalize`` when normalised).
    base : Policy, optional
        A residual run's base policy on ``eval_env``.
    residual : dict, optional
        A residual run's settings, ``{"base": spec, "scale": s}``.
    eval_episodes, eval_freq, save_freq : int
        Episodes per evaluation; env steps between evaluations and between saves.
    minutes : float, optional
        The time budget of this run (None: none).
    earlier_wall_s : float
        The wall time of the run's earlier calls, s (added to this one's in ``evaluations.csv``).
    best : tuple
        The (success rate, return) of the run's best checkpoint so far.
    metadata : dict
        What the exported networks record besides their steps and ``residual`` (the env, its
        arguments, the seed).
    observation : dict, optional
        The learner's observation settings (:func:`controllers.observations.check_observation`),
        recorded in the exported networks and used to fly them.
    """

    def __init__(self, eval_env, out: Path, venv, *, base=None, residual: dict | None = None,
                 eval_episodes: int = 10, eval_freq: int = 5_000, save_freq: int = 20_000,
                 minutes: float | None = None, earlier_wall_s: float = 0.0,
                 best: tuple = (-1.0, -math.inf), metadata: dict | None = None,
                 observation: dict | None = None):  # fmt: skip
        super().__init__()
        self.eval_env, self.out, self.venv = eval_env, Path(out), venv
        self.base, self.residual = base, residual
        self.eval_episodes, self.eval_freq, self.save_freq = eval_episodes, eval_freq, save_freq
        self.minutes = minutes
        self.best = best
        self.metadata = dict(metadata or {})
        self.observation = check_observation(observation)
        self.wall0, self.t0 = earlier_wall_s, time.perf_counter()
        #: The env steps at the last evaluation (-1: none yet).
        self.last_eval = -1
        self.next_eval = 0

    def wall_s(self) -> float:
        """The run's wall time so far, s (its earlier calls' and this one's)."""
        return self.wall0 + time.perf_counter() - self.t0

    def _init_callback(self) -> None:
        self.next_eval = self.model.num_timesteps + self.eval_freq

    def _on_step(self) -> bool:
        n = self.model.num_timesteps
        if n >= self.next_eval:
            self.next_eval = n + self.eval_freq
            self.evaluate()
        if self.n_calls % max(self.save_freq // self.venv.num_envs, 1) == 0:
            _save(self.model, self.venv, self.out, "last", buffer=True)
        return self.minutes is None or time.perf_counter() - self.t0 < 60.0 * self.minutes

    def network(self) -> mlp.MLP:
        """The current policy as a network, the normaliser folded in."""
        norm = isinstance(self.venv, VecNormalize)
        rms = self.venv.obs_rms if norm else None
        clip = self.venv.clip_obs if norm else np.inf
        meta = {**self.metadata, "steps": int(self.model.num_timesteps), "residual": self.residual}
        if self.observation != check_observation(None):  # plain networks keep their old metadata
            meta["observation"] = self.observation
        return mlp.from_sb3(self.model, rms, clip, **meta)

    def evaluate(self) -> dict:
        """Evaluate the current policy (see the class docstring); returns its row."""
        net = self.network()
        policy = compose(NetworkPolicy(net), self.eval_env, self.residual, self.observation,
                         self.base)  # fmt: skip
        seeds = range(EVAL_SEED0, EVAL_SEED0 + self.eval_episodes)
        row, _ = evaluate_policy(self.eval_env, policy, seeds)
        steps = int(self.model.num_timesteps)
        self.last_eval = steps
        row = {"steps": steps, "wall_s": self.wall_s(), **{k: row[k] for k in EVAL_COLUMNS[2:]}}
        path = self.out / "evaluations.csv"
        new = not path.exists()
        with path.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=EVAL_COLUMNS)
            if new:
                w.writeheader()
            w.writerow(row)
        score = (row["success_rate"], row["return_mean"])
        if score > self.best:
            self.best = score
            _save(self.model, self.venv, self.out, "best", buffer=False)
            net.save(self.out / "best.npz")
        log.info("%s at %d steps: %s", type(self.model).__name__.lower(), steps, row)
        return row


class ProgressBar(BaseCallback):
    """A tqdm bar over the training steps, from ``initial`` to ``total`` (None: unknown), shown
    when ``enabled`` (Stable-Baselines3's own bar needs ``rich``)."""

    def __init__(self, total: int | None, initial: int, enabled: bool):
        super().__init__()
        self.total, self.initial, self.enabled = total, initial, enabled

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm

        self.bar = tqdm(total=self.total, initial=self.initial, unit="step",
                        disable=not self.enabled)  # fmt: skip

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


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


def distill_dataset(dataset, out, epochs: int = 30, seed: int = 0, hidden=(128, 128)):
    """Behaviour cloning from a dataset of rollouts (:func:`lunar_gym.datasets.write_dataset`; a
    Minari dataset's id or folder, the ``data`` extra): the student of :func:`distill` fitted on
    every (observation, action) pair of its episodes (each step's observation before its action),
    without a teacher, so without CasADi; saved as ``OUT/distilled.npz`` for the dataset's env.
    Returns (student policy, report), the report's ``iterations`` 0 (no DAgger)."""
    from lunar_gym.datasets import load_dataset

    check_integer(epochs, "epochs", 1)
    t0 = time.perf_counter()
    data = load_dataset(dataset)
    episodes = list(data.iterate_episodes())
    if not episodes:
        raise ValueError(f"dataset {dataset} holds no episodes")
    x = np.concatenate([np.asarray(e.observations, np.float32)[:-1] for e in episodes])
    y = np.concatenate([np.asarray(e.actions, np.float32) for e in episodes])
    mean, std = x.mean(0), x.std(0) + 1e-6
    net = _student(x.shape[1], y.shape[1], tuple(hidden))
    loss = _fit(net, ((x - mean) / std).astype(np.float32), y, epochs, seed)
    env_id = data.spec.env_spec.id
    student = NetworkPolicy(_as_network(net, mean, std, env=env_id,
                                        dataset=data.spec.dataset_id))  # fmt: skip
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    student.network.save(out / "distilled.npz")
    log.info("cloned %d samples of %s: loss %.3g", len(x), data.spec.dataset_id, loss)
    return student, DistillReport(0, len(x), loss, time.perf_counter() - t0)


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
