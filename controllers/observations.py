"""What a learner sees beyond the env's observation: the deviation's Floquet coordinates, and memory.

Both are opt-in, for training (``lunar-gym train --floquet-observation --frames K``) and for the
policies trained so; the env's own observation (``observation_entries``, version v0) is never
changed by them.

Floquet coordinates (:class:`FloquetCoordinates`, :data:`FLOQUET_ENTRIES`)
    From the observation's estimated deviation from the nearest family point and that point's
    chi and nu (the entries ``position_deviation``, ``velocity_deviation``, ``chi``, ``nu``, read
    by name), the member's Floquet modes there (a :class:`lunar_gym.orbits.floquet.FloquetTable`,
    the one Floquet-mode control reads) give the unstable component ``beta = w . dx`` (VU: the
    smallest impulse that cancels it), the lever (where an impulse changes it most), the rest of
    the non-trivial deviation (the centre pair, or the other pair; a 6-vector, the projector's
    image of ``dx``) and the bound on that rest's peak distance to the family over the next
    revolution. They are appended after the env's entries, so every entry of the env keeps its
    slice (:func:`learner_layout` names them all). They are computed in Python per step, not in
    the env's kernel: the table (64 members x 129 phases of 6 x 6 forms) would have to enter the
    kernel's constants and every env would pay for it; computed here, only a learner that sees
    them pays for them.
Memory (:class:`StackedPolicy`, Gymnasium's ``FrameStackObservation`` in training)
    The learner's input is its last ``frames`` observations, oldest first, the first one repeated
    at an episode's start (Gymnasium's ``padding_type="reset"``), flattened (what
    Stable-Baselines3's MLP policies do to a (frames, n) observation).

A trained network records what it saw in its metadata (``observation``: :func:`check_observation`'s
dict), and :func:`controllers.learned.compose` rebuilds the same input at inference, in numpy.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from controllers.base import observation_rows
from lunar_gym.orbits.floquet import FloquetTable
from lunar_gym.validation import ParameterError, check_flag, check_integer

__all__ = [
    "FLOQUET_ENTRIES", "FloquetCoordinates", "FloquetObservation", "StackedPolicy",
    "check_observation", "learner_layout", "PLAIN",
]  # fmt: skip

#: The appended entries: name, size, meaning (each scaled as the env's entry of the same kind).
FLOQUET_ENTRIES = (
    ("floquet_unstable", 1, "unstable component w . dx of the estimated deviation (the impulse "
     "that cancels it), over dv_max"),
    ("floquet_lever", 1, "the lever there: the unstable mode's sensitivity to an impulse over its "
     "largest along the orbit (0 to 1)"),
    ("floquet_centre", 6, "the rest of the deviation (the other pair): position over the tube "
     "radius, velocity over dv_max"),
    ("floquet_centre_distance", 1, "bound on the rest's peak distance to the family over the next "
     "revolution, over the tube radius"),
)  # fmt: skip

#: The learner's observation when nothing is added: the env's, one frame.
PLAIN = {"floquet": False, "frames": 1}


def check_observation(value) -> dict:
    """The learner-observation settings ``{"floquet": bool, "frames": int >= 1}`` (None: plain;
    missing keys take :data:`PLAIN`'s values); a ParameterError names a bad one."""
    if value is None:
        return dict(PLAIN)
    if not isinstance(value, dict) or set(value) - set(PLAIN):
        raise ParameterError("observation", value, f"a dict with keys among {sorted(PLAIN)}")
    out = {**PLAIN, **value}
    out["floquet"] = check_flag(out["floquet"], "floquet")
    out["frames"] = check_integer(out["frames"], "frames", 1)
    return out


def learner_layout(env_layout, floquet: bool, residual: bool) -> dict:
    """Name -> slice of one frame of the learner's observation: the env's entries
    (``env_layout``, an :class:`lunar_gym.envs.spec.ObservationLayout`), then the Floquet entries
    (with ``floquet``), then ``base_action`` (3, a residual learner's)."""
    out = {name: env_layout[name] for name in env_layout.slices}
    start = env_layout.size
    for name, size, _ in FLOQUET_ENTRIES if floquet else ():
        out[name] = slice(start, start + size)
        start += size
    if residual:
        out["base_action"] = slice(start, start + 3)
    return out


class FloquetCoordinates:
    """The Floquet entries (:data:`FLOQUET_ENTRIES`, 9 numbers) of an env's observation(s).

    Parameters
    ----------
    env : FamilyKeepingEnv (wrapped or not)
        Whose observations are read (by entry name) and whose family's modes are tabulated.
    members, phases : int
        The Floquet table's members and nu samples (64, 128: Floquet-mode control's, so the two
        share the disk cache).
    """

    size = sum(s for _, s, _ in FLOQUET_ENTRIES)

    def __init__(self, env, members: int = 64, phases: int = 128):
        base = getattr(env, "unwrapped", env)
        for attr in ("model", "system", "config", "observation_layout", "velocity_weight"):
            if not hasattr(base, attr):
                raise TypeError(f"env must be a lunar_gym family-keeping env; it has no {attr!r}")
        self.layout = base.observation_layout
        self.model = base.model
        self.table = FloquetTable(base.model, base.velocity_weight, members, phases)
        s, cfg = base.system, base.config
        self._dv_max = s.from_mps(cfg.dv_max_mps)
        self._tube = s.from_km(cfg.tube_radius_km)
        self._read = self.layout.decoder(("chi", "nu"))
        sl_r, sl_v = self.layout["position_deviation"], self.layout["velocity_deviation"]
        self._dev = (sl_r, sl_v, self.layout.scale[sl_r], self.layout.scale[sl_v])
        self._chi = self.model.chi_range
        self._unscale = np.array([self._tube] * 3 + [self._dv_max] * 3)

    def one(self, o: np.ndarray) -> np.ndarray:
        """The entries (9,) of one observation (size,), float64."""
        d = self._read(o)
        chi = min(max(float(d["chi"][0]), self._chi[0]), self._chi[1])
        nu = math.atan2(float(d["nu"][1]), float(d["nu"][0]))
        sl_r, sl_v, sc_r, sc_v = self._dev
        dx = np.concatenate([o[sl_r] * sc_r, o[sl_v] * sc_v])
        pt = self.table.at(chi, nu)
        beta = float(pt.left_unstable @ dx) if pt.exponent > 0.0 else 0.0
        rest = math.sqrt(max(float(dx @ pt.rest_form @ dx), 0.0)) * pt.rest_peak
        centre = (pt.rest_projector @ dx) / self._unscale
        return np.concatenate([[beta / self._dv_max, pt.lever], centre, [rest / self._tube]])

    def __call__(self, observation) -> np.ndarray:
        """The entries (9,) or (n, 9), float32, of one observation or a batch."""
        rows, single = observation_rows(observation, self.layout.size)
        out = np.stack([self.one(r) for r in rows]).astype(np.float32)
        return out[0] if single else out


class FloquetObservation(gym.ObservationWrapper):
    """The env with the Floquet entries appended to its observation (a learner's env; a residual
    learner gets them through :class:`controllers.residual.ResidualWrapper`'s ``features``).
    ``learner_layout`` names every entry."""

    def __init__(self, env, features: FloquetCoordinates | None = None):
        super().__init__(env)
        self.features = features if features is not None else FloquetCoordinates(env)
        n = env.observation_space.shape[0] + self.features.size
        self.observation_space = spaces.Box(-np.inf, np.inf, (n,), np.float32)
        self.learner_layout = learner_layout(env.unwrapped.observation_layout, True, False)

    def observation(self, observation):
        """The env's observation with the Floquet entries after it."""
        obs = np.asarray(observation, dtype=np.float32)
        return np.concatenate([obs, self.features(observation)])


class StackedPolicy:
    """A policy of the last ``frames`` inputs (oldest first, flattened), for a policy trained on
    Gymnasium's ``FrameStackObservation``: each row of a batch keeps its own frames, and a row
    whose episode starts (``reset()``, ``episode_start``) fills them with its first input."""

    def __init__(self, policy, frames: int):
        self.policy = policy
        self.frames = check_integer(frames, "frames", 1)
        self._stack: np.ndarray | None = None  # (n, frames, size)

    def reset(self) -> None:
        """Forget every row's frames."""
        self._stack = None

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """The wrapped policy's action for the stacked inputs."""
        x = np.asarray(observation, dtype=np.float32)
        single = x.ndim == 1
        rows = x[None] if single else x
        n = rows.shape[0]
        fresh = np.zeros(n, dtype=bool)
        if (
            self._stack is None
            or self._stack.shape[0] != n
            or self._stack.shape[2] != rows.shape[1]
        ):
            self._stack = np.empty((n, self.frames, rows.shape[1]), dtype=np.float32)
            fresh[:] = True
        if episode_start is not None:
            fresh |= np.broadcast_to(np.asarray(episode_start, dtype=bool), (n,))
        self._stack[:, :-1] = self._stack[:, 1:]
        self._stack[:, -1] = rows
        self._stack[fresh] = rows[fresh][:, None, :]
        flat = self._stack.reshape(n, -1)
        action, _ = self.policy.predict(flat[0] if single else flat, deterministic=deterministic)
        return action, state
