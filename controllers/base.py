"""The policy protocol shared by the NMPC, the baselines and learned agents.

A policy follows Stable-Baselines3's model interface, so ``stable_baselines3.common.evaluation.
evaluate_policy`` and the project's own rollouts accept NMPC and RL agents alike::

    action, state = policy.predict(observation, state=None, episode_start=None, deterministic=True)

``observation`` is one observation (shape (19,)) or a batch (n, 19); the action has the matching
shape (3,) or (n, 3), in the env's action units ([-1, 1] per axis, times ``dv_max_mps``).
``reset()`` is called at the start of an episode (``predict`` also resets the rows whose
``episode_start`` is True). A policy may also offer ``prepare()``, work for the next sample that
can run between samples (the NMPC's split real-time iteration); callers that time the decision
call it after the action is out (``benchmarks/nmpc_speed.py``), and a policy whose ``prepare`` was
not called does that work in ``predict``.
"""

from __future__ import annotations

import time
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["Policy", "ZeroPolicy", "EpisodeRows", "observation_rows", "damped_gauss_newton"]


def observation_rows(observation, size: int) -> tuple[np.ndarray, bool]:
    """One observation (size,) or a batch (n, size) as float rows (n, size), and whether it was
    one; a ValueError for another shape or a non-finite entry."""
    obs = np.asarray(observation, dtype=np.float64)
    rows = obs[None] if obs.ndim == 1 else obs
    if rows.ndim != 2 or rows.shape[1] != size or not np.isfinite(rows).all():
        raise ValueError(
            f"observation must be one finite observation ({size},) or a batch (n, {size}), got "
            f"shape {obs.shape}"
        )
    return rows, obs.ndim == 1


def damped_gauss_newton(fun, z, max_iter: int, damping: float = 0.0, eps: float = 1e-7,
                        step_tol: float = 1e-9):  # fmt: skip
    """min ``|fun(z)|^2 + damping |z|^2`` by Gauss-Newton from z, the Jacobian of fun by central
    differences ``eps`` apart; every step is taken (the controllers' problems are mildly
    nonlinear), and the iteration stops after ``max_iter`` steps, a step below ``step_tol``, or
    where fun cannot be evaluated (it returns None). Returns (z, fun(z), fun(z0)); both values
    None when fun(z0) is None."""
    z = np.array(z, dtype=float)
    f = first = fun(z)
    if f is None:
        return z, None, None
    lam = np.sqrt(damping)
    eye = np.eye(z.size)
    for _ in range(max_iter):
        jac = np.empty((f.size, z.size))
        for j in range(z.size):
            hi, lo = fun(z + eps * eye[j]), fun(z - eps * eye[j])
            if hi is None or lo is None:
                return z, f, first
            jac[:, j] = (hi - lo) / (2 * eps)
        a = np.vstack([jac, lam * eye])
        d = np.linalg.lstsq(a, -np.concatenate([f, lam * z]), rcond=None)[0]
        trial = fun(z + d)
        if trial is None:
            break
        z, f = z + d, trial
        if np.linalg.norm(d) < step_tol:
            break
    return z, f, first


class EpisodeRows:
    """``predict`` and ``reset`` for a policy that acts row by row, each row one episode with a
    memory of its own (None when the episode starts): the subclass sets ``layout`` (the env's
    observation layout) and defines ``_act(memory, observation) -> (impulse (3,) in the action's
    units, memory, info)``; :attr:`last_info` holds each row's info with its ``solve_ms``."""

    layout: Any
    last_info: list

    def reset(self) -> None:
        """Forget the episodes."""
        self._memory = []

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """The action (3,) or (n, 3) for one observation or a batch, ``state`` unchanged."""
        obs2, single = observation_rows(observation, self.layout.size)
        n = obs2.shape[0]
        memory = getattr(self, "_memory", [])
        if len(memory) != n:
            memory = self._memory = [None] * n
        if episode_start is not None:
            for i in np.flatnonzero(np.broadcast_to(np.asarray(episode_start, bool), (n,))):
                memory[i] = None
        actions = np.zeros((n, 3), dtype=np.float32)
        self.last_info = []
        for i in range(n):
            t0 = time.perf_counter()
            actions[i], memory[i], info = self._act(memory[i], obs2[i])
            info["solve_ms"] = (time.perf_counter() - t0) * 1e3
            self.last_info.append(info)
        return (actions[0] if single else actions), state


@runtime_checkable
class Policy(Protocol):
    """What every controller provides (see the module docstring)."""

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """The action, (3,) for one observation or (n, 3) for a batch of n, and the (recurrent) state."""
        ...

    def reset(self) -> None:
        """Forget the episode (called when one starts)."""
        ...


class ZeroPolicy:
    """No impulse, ever: the uncontrolled baseline (station keeping is needed: it leaves the tube)."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """Zeros of the action's shape, ``state`` unchanged."""
        obs = np.asarray(observation)
        if obs.ndim not in (1, 2) or not np.all(np.isfinite(obs)):
            raise ValueError(
                f"observation must be one finite observation or a batch of them, got shape {obs.shape}"
            )
        return np.zeros(obs.shape[:-1] + (3,), dtype=np.float32), state

    def reset(self) -> None:
        """Nothing to reset."""
