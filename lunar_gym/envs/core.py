"""The simulator shared by :class:`FamilyKeepingEnv` and its native vector env.

:class:`Simulator` holds a batch of N episodes as arrays (N = 1 for the single env) and advances
them together: the batched numeric kernels do the same arithmetic per element whatever N is, and
every random draw of episode i comes from episode i's own ``numpy.random.Generator`` in a fixed
order, so a vector env reproduces N single envs bit for bit.

One step (one control interval Ts = T0 / impulses_per_rev, T0 the period of the starting member):

1. the impulse dV = action * dv_max changes the true velocity and the estimate's;
2. the truth is propagated over Ts with ``substeps`` RK4 substeps and the disturbance;
3. the EKF predicts over Ts, measures (range and line of sight) and updates;
4. the family model projects the true state (reward, termination) and the estimate (observation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lunar_gym.envs.kernels import nu_coefficients, score_observe, step_rows
from lunar_gym.family_model import _MAX_ITER, _STEP_TOL, FamilyModel
from lunar_gym.navigation import EKF, MeasurementModel, nees
from lunar_gym.orbits.families import load_family
from lunar_gym.perturbations import BiasAcceleration, Disturbance, make_disturbance
from lunar_gym.system import CR3BPSystem

__all__ = [
    "EnvConfig", "Simulator", "OBS_SIZE", "decode_bias", "decode_control_interval",
    "decode_observation",
]  # fmt: skip

OBS_SIZE = 19  # entries 19-21 (the bias estimate) are added with estimate_bias=True
BIAS_SCALE = 1e-3  # LU/TU^2: the paper's disturbance sigma, the scale of the bias entries
_NO_SUN = np.zeros((0, 4))
TERMINATION_REASONS = ("", "left_tube", "impact", "left_family_range", "diverged")


def _number(value, name: str, lo: float = 0.0, strict: bool = True) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    ok = math.isfinite(v) and (v > lo if strict else v >= lo)
    if not ok:
        rel = ">" if strict else ">="
        raise ValueError(f"{name} must be a finite number {rel} {lo:g}, got {value!r}")
    return v


def _integer(value, name: str, lo: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ValueError(f"{name} must be an integer >= {lo}, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class EnvConfig:
    """Validated settings of the environment (see :class:`FamilyKeepingEnv` for their meaning)."""

    family: str = "L2_halo_south"
    revolutions: float = 10.0
    impulses_per_rev: int = 20
    substeps: int = 50
    dv_max_mps: float = 1.0
    disturbance: object = "paper"
    observation: str = "estimate"
    navigation: bool = True
    observer: object = "moon"
    range_sigma_km: float = 1.0
    los_sigma_arcsec: float = 10.0
    estimate_bias: bool = False
    initial_position_sigma_km: float = 1.0
    initial_velocity_sigma_mps: float = 0.01
    tube_radius_km: float = 100.0
    distance_scale_km: float = 10.0
    dv_scale_mps: float = 0.1
    dv_weight: float = 1.0
    start_margin: float = 0.05

    def __post_init__(self):
        _number(self.revolutions, "revolutions")
        _integer(self.impulses_per_rev, "impulses_per_rev")
        _integer(self.substeps, "substeps")
        _number(self.dv_max_mps, "dv_max_mps")
        if self.observation not in ("estimate", "truth"):
            raise ValueError(f"observation must be 'estimate' or 'truth', got {self.observation!r}")
        for flag in ("navigation", "estimate_bias"):
            if not isinstance(getattr(self, flag), (bool, np.bool_)):
                raise ValueError(f"{flag} must be True or False, got {getattr(self, flag)!r}")
        if self.estimate_bias and not self.navigation:
            raise ValueError(
                "estimate_bias=True needs navigation=True (the bias is a filter state)"
            )
        _number(self.range_sigma_km, "range_sigma_km")
        _number(self.los_sigma_arcsec, "los_sigma_arcsec")
        _number(self.initial_position_sigma_km, "initial_position_sigma_km", strict=False)
        _number(self.initial_velocity_sigma_mps, "initial_velocity_sigma_mps", strict=False)
        _number(self.tube_radius_km, "tube_radius_km")
        _number(self.distance_scale_km, "distance_scale_km")
        _number(self.dv_scale_mps, "dv_scale_mps")
        _number(self.dv_weight, "dv_weight", strict=False)
        m = _number(self.start_margin, "start_margin", strict=False)
        if m >= 0.5:
            raise ValueError(f"start_margin must be in [0, 0.5), got {self.start_margin!r}")
        if self.initial_position_sigma_km >= self.tube_radius_km:
            raise ValueError(
                f"initial_position_sigma_km ({self.initial_position_sigma_km}) must be smaller than "
                f"tube_radius_km ({self.tube_radius_km})"
            )


def decode_observation(obs, model: FamilyModel, scales: np.ndarray) -> np.ndarray:
    """The estimated state (6,) or (N, 6), nondimensional, from observations (see the env manual).

    The control interval is :func:`decode_control_interval`'s."""
    o = np.asarray(obs, dtype=np.float64)
    xl = np.array([model.libration_point_x, 0.0, 0.0])
    out = np.empty(o.shape[:-1] + (6,))
    out[..., :3] = xl + o[..., 0:3] * scales[0]
    out[..., 3:] = o[..., 3:6] * scales[1]
    return out


def decode_bias(obs) -> np.ndarray:
    """The filter's bias estimate (LU/TU^2), (3,) or (N, 3), from observations of an env made with
    ``estimate_bias=True`` (entries 19-21)."""
    o = np.asarray(obs, dtype=np.float64)
    if o.shape[-1] != OBS_SIZE + 3:
        raise ValueError(
            f"observations carry a bias estimate only with estimate_bias=True (22 entries), got {o.shape}"
        )
    return o[..., OBS_SIZE:] * BIAS_SCALE


def decode_control_interval(obs, nominal_interval: float) -> np.ndarray:
    """The episode's control interval Ts (TU) from observations: scalar or (N,)."""
    o = np.asarray(obs, dtype=np.float64)
    return nominal_interval * (1.0 + o[..., 18])


class Simulator:
    """N episodes of the family-keeping problem, advanced together (see the module docstring)."""

    def __init__(self, config: EnvConfig, n: int, system: CR3BPSystem | None = None):
        self.config = config
        self.n = _integer(n, "num_envs")
        self.system = system or CR3BPSystem.earth_moon()
        self.model = load_family(config.family, self.system)
        self.disturbance: Disturbance = make_disturbance(config.disturbance)
        s = self.system
        members = self.model.members
        xl = np.array([self.model.libration_point_x, 0.0, 0.0])
        # observation scales: positions about the libration point, speeds, deviations
        self.scales = np.array(
            [
                float(np.max(np.linalg.norm(members["state"][:, :3] - xl, axis=1))),
                float(np.max(np.linalg.norm(members["state"][:, 3:], axis=1))),
                s.from_km(config.tube_radius_km),
                s.from_mps(config.dv_max_mps),
            ]
        )
        self.dv_max = s.from_mps(config.dv_max_mps)
        self.tube = s.from_km(config.tube_radius_km)
        # distance to the family in state space: a velocity error counts as the position error it
        # makes over one radian of the orbit (the mean member period / 2 pi, TU)
        self.velocity_weight = float(np.mean(members["period"])) / (2.0 * np.pi)
        # observation 18 gives each episode's control interval relative to this one (TU)
        self.nominal_interval = float(np.mean(members["period"])) / config.impulses_per_rev
        self._weights = np.array([1.0, 1.0, 1.0] + [self.velocity_weight] * 3)
        self.measurements = MeasurementModel(
            s, config.observer, config.range_sigma_km, config.los_sigma_arcsec
        )
        comps = self.disturbance.components
        if config.estimate_bias:  # the bias is a filter state: not process noise
            comps = tuple(c for c in comps if not isinstance(c, BiasAcceleration))
        self.accel_sigma = max(Disturbance(comps).filter_sigma(s, config.substeps), 1e-8)
        self.n_est = 9 if config.estimate_bias else 6
        # one filter for every row; each row passes its own interval at every step, so the dt given
        # here (1 TU) is never used
        self.ekf = EKF(
            1.0, config.substeps, s, self.measurements, accel_sigma=self.accel_sigma,
            estimate_bias=config.estimate_bias,
        )  # fmt: skip
        m = self.model
        lo, hi = m.chi_range
        pad = config.start_margin * (hi - lo)
        self.start_range = (lo + pad, hi - pad)
        self._meas = np.concatenate(
            [self.measurements.observer_position,
             [self.measurements.range_sigma, self.measurements.los_sigma]]
        )  # fmt: skip
        self._nuc = nu_coefficients(m.kind, m.libration_point_x, 1.0 - s.mu, m.branch)
        report_cov = config.navigation and config.observation == "estimate"
        self._score_prm = np.array(
            [
                1.0 - s.mu, s.from_km(s.secondary_radius_km), -s.mu, s.from_km(s.primary_radius_km),
                lo, hi, self.tube, s.from_km(config.distance_scale_km), config.dv_weight,
                s.from_mps(config.dv_scale_mps), m.libration_point_x, *self.scales,
                1.0 if report_cov else 0.0, self.nominal_interval,
            ]
        )  # fmt: skip
        self._rngs: list = []  # one Generator per row, set by the env that owns the simulator
        self._allocate()

    # ------------------------------------------------------------------ state
    def _allocate(self):
        n, k = self.n, self.n_est
        self.truth = np.zeros((n, 6))
        self.est = np.zeros((n, k))
        self.cov = np.zeros((n, k, k))
        self.dt = np.ones(n)
        self.t = np.zeros(n)
        self.steps = np.zeros(n, dtype=np.int64)
        self.max_steps = np.ones(n, dtype=np.int64)
        self.chi = np.zeros(n)
        self.nu = np.zeros(n)
        self.echi = np.zeros(n)
        self.enu = np.zeros(n)
        self.distance = np.zeros(n)
        self._dist = np.zeros((n, 2))
        self._obs = np.zeros((n, OBS_SIZE))
        self._reward = np.zeros(n)
        self._terminated = np.zeros(n, dtype=bool)
        self._truncated = np.zeros(n, dtype=bool)
        self.point = np.zeros((n, 6))
        self.epoint = np.zeros((n, 6))
        self.dv_total = np.zeros(n)
        self.last_dv = np.zeros(n)
        self.nis = np.zeros(n)
        self.nees = np.zeros(n)
        self.reason = np.zeros(n, dtype=np.int64)
        self.episodes: list = [None] * n

    def reset_rows(self, rows, rngs) -> None:
        """Start new episodes in ``rows``, drawing from ``rngs[i]`` for row i.

        Row i draws, in this order: chi, nu, the position and velocity dispersions, the
        disturbance's episode draws, the initial estimate error (6 normals) and the noise of the
        first measurement set; the numerics then run batched.
        """
        cfg, s, model = self.config, self.system, self.model
        rows = np.asarray(rows, dtype=np.int64)
        k = rows.size
        chi, nu, disp = np.empty(k), np.empty(k), np.empty((k, 6))
        for r, i in enumerate(rows):
            rng = rngs[i]
            chi[r] = rng.uniform(*self.start_range)
            nu[r] = rng.uniform(-np.pi, np.pi)
            disp[r] = rng.standard_normal(6)
            self.episodes[i] = self.disturbance.start(rng, s)
        x = model.evaluate(chi, nu)
        x[:, :3] += s.from_km(cfg.initial_position_sigma_km) * disp[:, :3]
        x[:, 3:] += s.from_mps(cfg.initial_velocity_sigma_mps) * disp[:, 3:]
        self.truth[rows] = x
        self.dt[rows] = model.period(chi) / cfg.impulses_per_rev
        self.t[rows] = 0.0
        self.steps[rows] = 0
        self.max_steps[rows] = max(1, int(round(cfg.revolutions * cfg.impulses_per_rev)))
        if cfg.navigation:
            gens = [rngs[i] for i in rows]
            x0, p0 = self.ekf.initial_estimate(x, gens)
            noise = np.stack([g.standard_normal(3) for g in gens])
            z = self.measurements.measure(x, noise)
            # the first measurement set, at t = 0: iterated, the prior being wide (384 km, 1 m/s)
            x0, p0, nis = self.ekf.iterated_update(x0, p0, z)
            self.est[rows], self.cov[rows], self.nis[rows] = x0, p0, nis
        else:
            self.est[rows, :6] = x
            self.cov[rows] = 0.0
            self.nis[rows] = 0.0
        self.chi[rows], self.nu[rows] = chi, nu
        self.echi[rows], self.enu[rows] = chi, nu
        self.dv_total[rows] = 0.0
        self.last_dv[rows] = 0.0
        self.reason[rows] = 0
        self._project(rows)
        self._nees(rows)
        self._score()  # observations of the new episodes (their reward and flags are unused)
        self.reason[rows] = 0  # a new episode has not ended, wherever it starts

    def _nees(self, rows) -> None:
        if self.config.navigation:
            self.nees[rows] = nees(self.est[rows, :6], self.cov[rows, :6, :6], self.truth[rows])

    def _project(self, rows) -> None:
        model, vw = self.model, self.velocity_weight
        p = model.project(
            self.truth[rows], self.chi[rows], model.nu_angle(self.truth[rows]), velocity_weight=vw
        )
        self.chi[rows], self.nu[rows] = p.chi, p.nu
        self._dist[rows, 0], self._dist[rows, 1] = p.distance, p.velocity_distance
        self._set_distance(rows)
        self.point[rows] = p.point
        if self.config.observation == "truth":
            self.echi[rows], self.enu[rows], self.epoint[rows] = p.chi, p.nu, p.point
            return
        e = self.est[rows, :6]
        q = model.project(e, self.echi[rows], model.nu_angle(e), velocity_weight=vw)
        self.echi[rows], self.enu[rows], self.epoint[rows] = q.chi, q.nu, q.point

    def _set_distance(self, rows) -> None:
        """The state-space distance to the family: sqrt(|dr|^2 + (w |dv|)^2), LU."""
        dr, dvel = self._dist[rows, 0], self._dist[rows, 1]
        self.distance[rows] = np.sqrt(dr**2 + (self.velocity_weight * dvel) ** 2)

    def step(self, actions: np.ndarray, active=None):
        """Advance the ``active`` rows (default all) one interval.

        Inactive rows are left untouched and draw nothing from their generators. Returns (reward,
        terminated, truncated) arrays over all rows (meaningful for the active ones).
        """
        cfg, s = self.config, self.system
        a = np.asarray(actions, dtype=np.float64).reshape(self.n, 3)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {actions!r}")
        rows = np.arange(self.n) if active is None else np.flatnonzero(active)
        dv = np.clip(a[rows], -1.0, 1.0) * self.dv_max  # applied by the kernel, truth and estimate
        self.last_dv[rows] = np.linalg.norm(dv, axis=1)
        self.dv_total[rows] += self.last_dv[rows]
        n_sub = cfg.substeps
        k = rows.size
        acc = np.zeros((k, n_sub, 3))
        sun = np.zeros((k, 4))
        has_sun = False
        noise = np.empty((k, 3))
        for r, i in enumerate(rows):  # each row draws from its own generator, in a fixed order
            h = self.dt[i] / n_sub
            a_i, s_i = self.disturbance.interval(
                self.episodes[i], self._rngs[i], self.t[i], h, n_sub, s
            )
            if a_i is not None:
                acc[r] = a_i
            if s_i is not None:
                sun[r], has_sun = s_i, True
            noise[r] = self._rngs[i].standard_normal(3)
        self.reason[rows] = 0
        step_rows(
            rows, self.truth, self.est, self.cov, dv, self.dt, n_sub, s.mu, acc,
            sun if has_sun else _NO_SUN, noise, cfg.navigation, self.ekf._prm,
            self._meas, self.model._packed, self._weights, _STEP_TOL, _MAX_ITER,
            self._nuc, self.chi, self.nu, self.echi, self.enu, self.point, self.epoint,
            self._dist, self.nis, self.nees, self.reason, cfg.observation == "estimate",
        )  # fmt: skip
        self._set_distance(rows)
        self.t[rows] += self.dt[rows]
        self.steps[rows] += 1
        return self._score()

    def _score(self):
        """Termination, reward and observations of every row (one kernel call)."""
        src = self.truth if self.config.observation == "truth" else self.est
        score_observe(
            self.truth, src, self.cov, self.chi, self.echi, self.enu, self.epoint, self.distance, self.last_dv,
            self.steps, self.max_steps, self.reason, self.dt, self._score_prm, self._obs, self._reward,
            self._terminated, self._truncated,
        )  # fmt: skip
        return self._reward.copy(), self._terminated.copy(), self._truncated.copy()

    # ------------------------------------------------------------ observations
    @property
    def obs_size(self) -> int:
        """Entries of an observation: 19, or 22 with the bias estimate."""
        return OBS_SIZE + 3 if self.config.estimate_bias else OBS_SIZE

    def observations(self) -> np.ndarray:
        """(N, obs_size) float32 observations (see the env manual), as of the last step or reset."""
        if self.config.estimate_bias:
            return np.concatenate([self._obs, self.est[:, 6:9] / BIAS_SCALE], axis=1).astype(
                np.float32
            )
        return self._obs.astype(np.float32)

    def infos(self, rows) -> dict:
        """``info`` entries of ``rows`` as arrays (one entry per row; see the env manual)."""
        s = self.system
        info = {
            "true_state": self.truth[rows].copy(),
            "estimate": self.est[rows, :6].copy(),
            "covariance": self.cov[rows, :6, :6].copy(),
            "chi": self.chi[rows].copy(),
            "nu": self.nu[rows].copy(),
            "distance_km": s.to_km(self.distance[rows]),
            "position_distance_km": s.to_km(self._dist[rows, 0]),
            "velocity_distance_mps": s.to_mps(self._dist[rows, 1]),
            "dv_mps": s.to_mps(self.last_dv[rows]),
            "dv_total_mps": s.to_mps(self.dv_total[rows]),
            "time_days": s.to_days(self.t[rows]),
            "nees": self.nees[rows].copy(),
            "nis": self.nis[rows].copy(),
            "termination": np.array(TERMINATION_REASONS, dtype=object)[self.reason[rows]],
        }
        if self.config.estimate_bias:
            info["bias_estimate"] = self.est[rows, 6:9].copy()
            info["bias_covariance"] = self.cov[rows, 6:9, 6:9].copy()
        return info

    def info_row(self, i: int) -> dict:
        """``info`` of row i (the single env's): numpy scalars and arrays."""
        return {key: value[0] for key, value in self.infos(np.array([i])).items()}
