"""The family-keeping environment: keep a spacecraft anywhere in a family of periodic orbits."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lunar_gym.envs.core import ObservationDecoders, Simulator
from lunar_gym.envs.render import Renderer
from lunar_gym.envs.settings import EnvConfig

__all__ = ["FamilyKeepingEnv"]


class FamilyKeepingEnv(ObservationDecoders, gym.Env):
    """
    Description
    -----------

    A spacecraft near an Earth-Moon libration point must stay in a family of periodic orbits
    (Lyapunov, halo or NRHO) of the circular restricted three-body problem, anywhere in the family
    rather than on one reference orbit (Atallah & Servadio, AAS 25-623). Every step is one control
    interval Ts = T0 / ``impulses_per_rev`` (T0: the period of the starting member): the agent
    gives an impulse, the true state is propagated over Ts under a disturbance by an
    error-controlled integrator (Dormand-Prince 5(4)), an extended Kalman filter with its own,
    simpler prediction model processes a range and line-of-sight measurement taken at the end of
    the interval, and the family model P(chi, nu) gives the distance to the family. Internally
    everything is nondimensional (LU, TU); ``info`` gives km, m/s and days where named so.

    Action Space
    ------------

    ``Box(-1, 1, (3,), float32)``: the impulse dV = action * ``dv_max_mps`` per axis of the rotating
    frame, applied at the start of the interval (values outside [-1, 1] are clipped; non-finite
    actions raise ``ValueError``). ``dv_max_mps`` is 0.25 m/s by default, the size of the largest
    impulses station keeping needs under the ``paper`` disturbance, so that an agent's
    exploration noise in these units is of the size of real impulses.

    Observation Space
    -----------------

    ``Box(-inf, inf, (19,), float32)`` (22 with ``estimate_bias=True``), built from the filter's
    estimate (or the truth with ``observation="truth"``), entries of order one:

    .. observation-table::

    ``env.unwrapped.observation_layout`` gives each entry's slice by name and decodes it
    (:class:`~lunar_gym.envs.spec.ObservationLayout`); :meth:`decode_observation` returns the
    estimated state (nondimensional), :meth:`decode_control_interval` the episode's Ts (TU) and
    :meth:`decode_bias` the bias estimate (LU/TU^2). The nearest family point is the one in the
    state-space metric of the Rewards section.

    Rewards
    -------

    ``r = reward_alive - min((d / distance_scale_km)^2, distance_cap) - dv_weight * |dV| /
    dv_scale_mps`` per step, d the distance of the TRUE state to the nearest family point (km),
    so that returns are comparable between families. The default task pays 1 for every step with
    ``distance_scale_km`` = 100 km (the tube), ``distance_cap`` = 1 and ``dv_scale_mps`` = 0.5 m/s: a
    step's reward lies in [-0.87, 1] and leaving the tube costs the steps not flown, so no
    running normalisation is needed. ``task="paper"`` gives the first release's reward: no alive
    term, ``(d / 10 km)^2`` uncapped, ``|dV| / 0.1 m/s``, and on termination ``(tube_radius_km /
    distance_scale_km)^2`` for the terminating step and each step left. The distance is taken in
    state space, ``d = sqrt(|dr|^2 + (w |dv|)^2)`` with w = (mean member period) / 2 pi: a velocity
    error counts as the position error it makes over one radian of the orbit (a position-only
    distance would be blind to speed errors). ``info`` also gives both parts.

    Starting State
    --------------

    A family point with chi uniform in the family's range (less ``start_margin`` of it at each
    end), or in ``start_chi_km``, and nu uniform, displaced by the insertion error. The estimate
    is drawn from N(truth, P0) with P0 = 1e-6 I6 (the paper's) and updated with one measurement set
    taken at t = 0. Then, as missions do, the spacecraft coasts ``od_intervals`` intervals (1 by
    default) of orbit determination before the first decision: one measurement set observes the
    position but not the velocity, one more interval brings the velocity to a few cm/s. The first
    observation is the one after the arc; ``info["time_days"]`` counts the arc. ``task="paper"``
    decides at t = 0.

    ``reset(options=...)`` starts where asked: ``{"chi_km": ..., "nu": ...}`` (each may be left out;
    chi within the family's range, km; nu in radians) and ``"insertion_error": False`` to start on
    the family point itself; the random numbers are drawn either way, so a seed keeps its stream.
    The vector env takes a value for all sub-envs or one per sub-env.

    Episode End
    -----------

    Terminated (``info["termination"]``) when the true distance to the family exceeds
    ``tube_radius_km`` (``left_tube``), when the true state is inside the Moon or the Earth at the
    end of an interval (``impact``), when the nearest family point sits at an end of the family's
    chi range with the state more than 5% of the tube radius away (``left_family_range``), or when
    the truth cannot be propagated or the filter fails (``diverged``; the state reported is then
    the last good one). Truncated after ``revolutions * impulses_per_rev`` steps;
    ``info["is_success"]`` is then True.

    ``info`` holds ``true_state`` and ``estimate`` (6 nondimensional numbers each),
    ``covariance`` (6 x 6), ``chi``, ``nu``, ``distance_km`` (with its parts
    ``position_distance_km`` and ``velocity_distance_mps``), ``dv_mps``, ``dv_total_mps``,
    ``time_days``, ``nees``, ``nis``, ``termination`` (reason, or "") and, at the end of an episode,
    ``is_success``; with ``estimate_bias=True`` also ``bias_estimate`` (LU/TU^2) and
    ``bias_covariance`` (3 x 3); with ``reference="baseline"`` also ``phase_drift_days``; with
    ``mission_info`` also ``position_deviation_km``, ``perilune_epoch_offset_h``,
    ``position_sigma_km``, ``velocity_sigma_mps``, ``maneuvers`` and ``od_measurements``
    (:data:`lunar_gym.envs.spec.MISSION_INFO`). With ``tracking`` the observation's estimate and
    sigmas, and ``info``'s ``estimate``, ``covariance`` and ``nees``, are the ground-tracking
    filter's (rotating frame).

    Arguments
    ---------

    ``gym.make("lunar_gym/FamilyKeeping-v0", family="L2_halo_south", ...)`` takes every setting
    below as a keyword, or a part whole (``actuator=Actuator(dv_max_mps=0.2)``, the parts of
    :mod:`lunar_gym.envs.settings`); flat keywords, a registered id's included, are applied over a
    part given whole. Settings marked "preset" take the value of ``task``'s preset
    (:data:`~lunar_gym.envs.settings.TASKS`). ``render_mode`` is ``"rgb_array"`` (a uint8 frame:
    the trajectory so far against the family in the xy, xz and yz projections) or ``"human"``.

    .. settings-table::

    Version History
    ---------------

    * ``GatewayNRHO-v1``, lunar_gym 0.3 (a new id; v0 unchanged, bit for bit): the Gateway
      scenario as operations fly it, with ground tracking (``tracking="dsn"``), one decision per
      revolution at apolune and ``mission_info``; ``tracking``, ``decision_phase`` and
      ``mission_info`` were added.
    * v0, lunar_gym 0.3 (the ids were kept; every keyword works as before): the settings became
      parts (:mod:`lunar_gym.envs.settings`); ``truth``, ``epoch`` and ``reference`` were added,
      with ``GatewayNRHO-v0`` and ``BicircularNRHO-v0``, and the execution and OD error models;
      then the SRP with eclipses came into the ephemeris world (with ``srp_error_fraction``), and
      ``GatewayNRHO-v0``'s default disturbance became ``"srp"`` (``disturbance="none"`` gives its
      earlier episodes bit for bit); ``filter_model``, ``filter_tolerance`` and
      ``filter_covariance_stride`` were added (``filter_covariance_stride=1`` gives the earlier
      filter's bits).
    * v0, lunar_gym 0.2 (the ids were kept; episodes of the same seed differ from 0.1's): the
      default task became ``"learning"`` (an orbit-determination arc, a 0.25 m/s actuator, a
      bounded reward; ``task="paper"`` restores the first release's posing);
      ``reset(options=...)``, ``start_chi_km`` and ``basis`` were added; the truth is integrated
      to ``truth_tolerance`` instead of RK4 with ``substeps`` (passing it raises an error saying
      so), the filter has its own ``filter_substeps``, and the white disturbance is defined by its
      PSD.
    * v0, lunar_gym 0.1: initial version.

    Example
    -------

    >>> import gymnasium as gym
    >>> import lunar_gym
    >>> env = gym.make("lunar_gym/L2Halo-v0")
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, round(info["distance_km"]) < 100
    ((19,), True)
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, **kwargs: Any):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, got "
                f"{render_mode!r}"
            )
        self.config = EnvConfig.from_kwargs(kwargs)
        self.render_mode = render_mode
        self._sim = Simulator(self.config, 1)
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (self._sim.obs_size,), np.float32)
        self._renderer = Renderer(self._sim.model, render_mode) if render_mode else None
        self._started = False

    @property
    def model(self):
        """The family model (:class:`lunar_gym.FamilyModel`) the env keeps the spacecraft in."""
        return self._sim.model

    @property
    def system(self):
        return self._sim.system

    @property
    def velocity_weight(self) -> float:
        """The distance's weight on velocity, TU: ``distance_km`` is the norm of the position
        error and this times the velocity error (a velocity error counts as the position error it
        makes over one radian of the orbit: the mean member period over 2 pi)."""
        return self._sim.velocity_weight

    @property
    def control_interval(self) -> float:
        """Ts of the current episode, TU."""
        return float(self._sim.state["dt"][0])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        sim = self._sim
        sim.reset_rows([0], [self.np_random], options)
        self._started = True
        if self._renderer is not None:
            self._renderer.start(sim.state["truth"][0], sim.state["est"][0, :6])
            if self.render_mode == "human":
                self._renderer.show()
        return sim.observation_row(0), sim.info_row(0)

    def step(self, action):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,) or not all(map(math.isfinite, a.tolist())):
            raise ValueError(f"action must be 3 finite numbers, got {action!r}")
        sim = self._sim
        reward, terminated, truncated = sim.step_row(a, self.np_random)
        obs = sim.observation_row(0)
        info = sim.info_row(0)
        if terminated or truncated:
            info["is_success"] = truncated
        if self._renderer is not None:
            self._renderer.add(sim.state["truth"][0], sim.state["est"][0, :6])
            if self.render_mode == "human":
                self._renderer.show()
        return obs, reward, terminated, truncated, info

    def render(self):
        if self._renderer is None:
            return None
        if not self._started:
            raise RuntimeError("call reset() before render()")
        if self.render_mode == "rgb_array":
            return self._renderer.frame()
        self._renderer.show()
        return None

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
