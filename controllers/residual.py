"""Residual policies: a learned correction, scaled small, added to a base policy's impulse.

:class:`ResidualWrapper` is the environment a learner sees: its observation is the env's with the
base policy's action appended (3 entries, in action units), its action a correction in [-1, 1]^3
that is added, times ``scale``, to the base action before the env clips and applies it. A zero
correction therefore flies the base policy exactly. With ``features`` (a callable of the env's
observation, such as :class:`controllers.observations.FloquetCoordinates`) its entries go between
the observation and the base action; the base always sees the env's own observation. :class:`ResidualPolicy` is the same sum as a
policy of the plain env (what evaluation, the command line and the shipped residual policies use),
and :func:`augment` the one place where the learner's observation is made, for both.

The base is any policy of :mod:`controllers.base`'s protocol: the NMPC (``nmpc:fixed_chi``),
Floquet-mode control (``floquet``), a distilled or trained network, ``zero``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lunar_gym.validation import check_number

__all__ = ["ResidualWrapper", "ResidualPolicy", "augment", "DEFAULT_SCALE"]

#: The correction's reach, as a fraction of the env's impulse limit ``dv_max_mps``.
DEFAULT_SCALE = 0.25


def augment(obs, base_action, features=None) -> np.ndarray:
    """The learner's observation: the env's observation(s), ``features(obs)`` when given, then the
    base action(s)."""
    parts = [np.asarray(obs, dtype=np.float32)]
    if features is not None:
        parts.append(np.asarray(features(obs), dtype=np.float32))
    parts.append(np.asarray(base_action, dtype=np.float32))
    return np.concatenate(parts, axis=-1)


def combine(base_action, correction, scale: float) -> np.ndarray:
    """The impulse applied: base + scale * correction, in action units, clipped to [-1, 1]."""
    a = np.asarray(base_action, dtype=np.float32) + np.float32(scale) * np.asarray(
        correction, dtype=np.float32
    )
    return np.clip(a, -1.0, 1.0)


class ResidualWrapper(gym.Wrapper):
    """The env as a residual learner sees it (see the module docstring).

    Parameters
    ----------
    env : gymnasium.Env
        A family-keeping env (single).
    base : Policy
        The base policy; it is reset at every episode start and sees the env's observations.
    scale : float
        The correction's reach in units of the env's action (default :data:`DEFAULT_SCALE`).
    features : callable, optional
        Entries computed from the env's observation, put before the base action (the Floquet
        coordinates, :class:`controllers.observations.FloquetCoordinates`; None: none).
    """

    def __init__(self, env, base, scale: float = DEFAULT_SCALE, features=None):
        super().__init__(env)
        self.base = base
        self.scale = check_number(scale, "residual scale", 0, lo_open=True)
        self.features = features
        n = env.observation_space.shape[0] + 3 + (0 if features is None else features.size)
        self.observation_space = spaces.Box(-np.inf, np.inf, (n,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self._base_action = np.zeros(3, np.float32)

    def _observe(self, obs):
        self._base_action = np.asarray(self.base.predict(obs)[0], dtype=np.float32)
        return augment(obs, self._base_action, self.features)

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.base.reset()
        augmented = self._observe(obs)
        info["base_action"] = self._base_action
        return augmented, info

    def step(self, action):
        applied = combine(self._base_action, action, self.scale)
        obs, reward, terminated, truncated, info = self.env.step(applied)
        augmented = self._observe(obs)
        info["base_action"] = self._base_action  # the base's action for the returned observation
        return augmented, reward, terminated, truncated, info


class ResidualPolicy:
    """base + scale * correction as one policy of the plain env.

    ``correction`` is a policy of the augmented observation (a trained network, or one with memory,
    :class:`controllers.observations.StackedPolicy`), ``features`` as :class:`ResidualWrapper`'s;
    ``predict`` takes one observation or a batch, as every policy does.
    """

    def __init__(self, base, correction, scale: float = DEFAULT_SCALE, features=None):
        self.base, self.correction = base, correction
        self.scale = check_number(scale, "residual scale", 0, lo_open=True)
        self.features = features

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        base_action, _ = self.base.predict(observation, episode_start=episode_start)
        learner = augment(observation, base_action, self.features)
        corr, _ = self.correction.predict(learner, episode_start=episode_start)
        return combine(base_action, corr, self.scale), state

    def reset(self) -> None:
        self.base.reset()
        self.correction.reset()
