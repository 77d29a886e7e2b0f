"""Learned policies, to fly: networks saved as ``.npz``, Stable-Baselines3 checkpoints, the shipped
policies.

A network (:class:`controllers.mlp.MLP`) flies as a :class:`NetworkPolicy` in numpy, whatever
trained it; a checkpoint (``X.zip``, with ``X_vecnormalize.pkl`` beside it when its run normalised
observations) flies as an :class:`SB3Policy`, which exports its actor to the same network (loading
it needs the ``rl`` extra). A residual network (trained by ``lunar-gym train --residual BASE``)
carries its base's spec: :func:`controllers.specs.make_policy` builds the base and composes the two
(:class:`controllers.residual.ResidualPolicy`), so the functions here return the residual's settings
beside the network rather than building policies themselves. A network trained on more than the
env's observation (the Floquet coordinates, the last frames: its ``observation`` metadata,
:mod:`controllers.observations`) is flown through :func:`compose`, which makes the same input in
numpy. The shipped policies are listed in ``controllers/policies/manifest.json``
(:func:`shipped_file`).
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np

from controllers import mlp
from controllers.hyperparams import HYPERPARAMS
from controllers.observations import (
    FloquetCoordinates,
    StackedPolicy,
    check_observation,
)
from controllers.residual import ResidualPolicy
from lunar_gym.validation import check_choice

__all__ = [
    "ALGOS", "POLICIES_DIR", "NetworkPolicy", "SB3Policy", "algo_class", "check_spaces",
    "compose", "env_inputs", "normaliser_path", "observation_of", "read_network", "residual_of",
    "shipped_file",
]  # fmt: skip

#: The Stable-Baselines3 algorithms the trainer uses and the checkpoints this module reads: those
#: with training defaults (:data:`controllers.hyperparams.HYPERPARAMS`).
ALGOS = tuple(HYPERPARAMS)
#: The shipped policies and their manifest.
POLICIES_DIR = Path(__file__).resolve().parent / "policies"


def algo_class(algo: str):
    """The Stable-Baselines3 class of ``algo`` (one of :data:`ALGOS`)."""
    check_choice(algo, "algo", ALGOS)
    try:
        import stable_baselines3 as sb3
    except ImportError as exc:  # pragma: no cover - the rl extra is installed by the tests
        raise RuntimeError("this needs the rl extra: pip install 'lunar-gym[rl]'") from exc
    return getattr(sb3, algo.upper())


def check_spaces(env, obs_shape, act_shape, what: str) -> None:
    """Fail unless ``env``'s (single) observation and action shapes are the ones given."""
    base = getattr(env, "unwrapped", env)
    o = tuple(getattr(base, "single_observation_space", base.observation_space).shape)
    a = tuple(getattr(base, "single_action_space", base.action_space).shape)
    if tuple(obs_shape) != o or tuple(act_shape) != a:
        raise ValueError(
            f"{what} was trained for observations {tuple(obs_shape)} and actions "
            f"{tuple(act_shape)}, this env has {o} and {a}"
        )


class NetworkPolicy:
    """A network (:class:`controllers.mlp.MLP`) as a policy: observation(s) in, action(s) out."""

    def __init__(self, network: mlp.MLP):
        self.network = network

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs = np.asarray(observation)
        if obs.shape[-1] != self.network.n_inputs:
            raise ValueError(
                f"observation must have {self.network.n_inputs} entries, got shape {obs.shape}"
            )
        return self.network(obs), state

    def reset(self) -> None:
        """Stateless."""


def env_inputs(n_inputs: int, residual, observation, what: str) -> int:
    """The env observation entries of a learner with ``n_inputs`` inputs: one frame is the
    observation, the Floquet entries (``observation["floquet"]``) and a residual's base action,
    times ``observation["frames"]``; a ValueError naming ``what`` when the inputs do not split so.
    """
    o = check_observation(observation)
    extra = (FloquetCoordinates.size if o["floquet"] else 0) + (3 if residual else 0)
    if n_inputs % o["frames"] or n_inputs // o["frames"] <= extra:
        raise ValueError(f"{what}: {n_inputs} inputs do not fit {o}")
    return n_inputs // o["frames"] - extra


def read_network(path, env) -> tuple[NetworkPolicy, dict | None]:
    """The network saved at ``path`` (.npz) as a policy of its inputs, and its residual settings
    (``{"base": spec, "scale": s}``; None for a policy of its own); a ValueError unless its
    inputs are those it would see on ``env`` (:func:`env_inputs`). :func:`compose` makes the
    policy of ``env``'s observation."""
    net = mlp.load(path)
    residual = net.metadata.get("residual")
    what = f"network {path}"
    n_env = env_inputs(net.n_inputs, residual, net.metadata.get("observation"), what)
    check_spaces(env, (n_env,), (net.n_outputs,), what)
    return NetworkPolicy(net), residual


def compose(policy, env, residual=None, observation=None, base=None):
    """The policy of ``env``'s observation made of a learner ``policy`` of its inputs: the Floquet
    entries computed from the observation and the frames stacked when ``observation`` says so
    (:mod:`controllers.observations`), added as a correction to ``base`` when ``residual``
    (``{"base": spec, "scale": s}``; ``base`` the policy that spec names). With neither, the
    learner itself, as before."""
    o = check_observation(observation)
    features = FloquetCoordinates(env) if o["floquet"] else None
    if o["frames"] > 1:
        policy = StackedPolicy(policy, o["frames"])
    if residual:
        if base is None:
            raise ValueError(f"a correction of {residual['base']!r} needs its base policy")
        return ResidualPolicy(base, policy, residual["scale"], features)
    if features is None and o["frames"] == 1:
        return policy
    return _Augmented(policy, features)


class _Augmented:
    """A policy of the env's observation with ``features`` appended (None: none), for a learner
    of its own trained on :class:`controllers.observations.FloquetObservation`."""

    def __init__(self, policy, features):
        self.policy, self.features = policy, features

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        x = np.asarray(observation, dtype=np.float32)
        if self.features is not None:
            x = np.concatenate([x, self.features(observation)], axis=-1)
        return self.policy.predict(x, episode_start=episode_start)[0], state

    def reset(self) -> None:
        self.policy.reset()


def shipped_file(env, kind: str = "scratch") -> Path:
    """The file of the policy shipped for ``env``'s id: ``kind`` ``scratch`` (the best trained from
    scratch) or ``residual`` (a correction to the NMPC); see ``controllers/policies/manifest.json``."""
    check_choice(kind, "kind", ("scratch", "residual"))
    spec = getattr(getattr(env, "unwrapped", env), "spec", None) or getattr(env, "spec", None)
    env_id = getattr(spec, "id", None)
    manifest = json.loads((POLICIES_DIR / "manifest.json").read_text())
    entry = manifest.get(env_id, {}).get(kind)
    if entry is None:
        have = ", ".join(f"{k} ({', '.join(v)})" for k, v in manifest.items())
        raise ValueError(f"no pretrained {kind} policy for {env_id!r}; shipped: {have}")
    return POLICIES_DIR / entry["file"]


def normaliser_path(checkpoint: Path) -> Path:
    """Where the observation normaliser of a checkpoint is saved (beside it)."""
    return checkpoint.with_name(f"{checkpoint.stem}_vecnormalize.pkl")


def residual_of(checkpoint: Path) -> dict | None:
    """The residual settings of the run a checkpoint belongs to (its run.json), or None."""
    run = checkpoint.with_name("run.json")
    if not run.exists():
        return None
    return json.loads(run.read_text()).get("residual")


def observation_of(checkpoint: Path) -> dict:
    """The learner-observation settings of the run a checkpoint belongs to (its run.json;
    :func:`controllers.observations.check_observation`'s dict, plain without one)."""
    run = checkpoint.with_name("run.json")
    value = json.loads(run.read_text()).get("observation") if run.exists() else None
    return check_observation(value)


class SB3Policy:
    """A Stable-Baselines3 checkpoint as a policy; it flies the exported network.

    A residual run's checkpoint needs its ``base`` policy (``make_policy`` of the spec in the
    run's ``run.json``; :func:`controllers.specs.make_policy` of the checkpoint's path does it).
    """

    def __init__(self, path, env, base=None):
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no checkpoint at {path}")
        from stable_baselines3.common.save_util import load_from_zip_file

        try:
            data, _, _ = load_from_zip_file(str(path), device="cpu", load_data=True)
            module = data["policy_class"].__module__
        except Exception as exc:  # not an SB3 zip at all
            raise ValueError(f"{path} is not a Stable-Baselines3 checkpoint ({exc})") from None
        algo = next((a for a in ALGOS if f".{a}." in module or module.endswith(f".{a}")), None)
        if algo is None and ".common." in module:
            algo = "ppo"  # on-policy algorithms keep their policies in common
        if algo is None:
            names = ", ".join(a.upper() for a in ALGOS)
            raise ValueError(f"{path} is not a checkpoint of {names} ({module})")
        self.model = algo_class(algo).load(str(path), device="cpu")
        self.algo = algo
        norm = normaliser_path(path)
        rms = clip = None
        if norm.exists():
            with norm.open("rb") as f:
                vn = pickle.load(f)
            rms, clip = vn.obs_rms, vn.clip_obs
        self.network = mlp.from_sb3(self.model, rms, clip if clip is not None else np.inf)
        self.residual = residual_of(path)
        self.observation = observation_of(path)
        what = f"checkpoint {path}"
        n_inputs = int(np.prod(self.model.observation_space.shape))
        n_obs = env_inputs(n_inputs, self.residual, self.observation, what)
        check_spaces(env, (n_obs,), self.model.action_space.shape, what)
        if self.residual and base is None:
            raise ValueError(
                f"{path} is a correction of {self.residual['base']!r}: pass that policy as "
                "base, or build both with controllers.specs.make_policy(path, env)"
            )
        self._policy = compose(
            NetworkPolicy(self.network), env, self.residual, self.observation, base
        )

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return self._policy.predict(observation, state, episode_start, deterministic)

    def reset(self) -> None:
        self._policy.reset()
