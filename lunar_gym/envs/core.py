"""The simulator shared by :class:`FamilyKeepingEnv` and its native vector env.

:class:`Simulator` holds a batch of N episodes as named arrays (N = 1 for the single env; the
layouts are :mod:`lunar_gym.envs.spec`'s) and advances them together with the kernels of
:mod:`lunar_gym.envs.kernels`: the per-row arithmetic is the same whatever N is, and every random
draw of episode i comes from episode i's own ``numpy.random.Generator`` in a fixed order, so a vector
env reproduces N single envs bit for bit.

One step (one control interval Ts = T0 / impulses_per_rev, T0 the period of the starting member):

1. the impulse dV = action * dv_max changes the true velocity and the estimate's;
2. the truth is propagated over Ts with the disturbance by the Dormand-Prince 5(4) pair to
   ``truth_tolerance`` (:mod:`lunar_gym.core.dopri`), stopping at the disturbance's hold slots;
3. the EKF predicts over Ts with its own model (``filter_substeps`` fixed RK4 substeps, the
   covariance over ``filter_covariance_stride`` of them at a time, or with
   ``filter_model="dopri"`` the truth's integrator without the disturbance), measures
   (range and line of sight) and updates;
4. the family model projects the true state (reward, termination) and the estimate (observation).
"""

from __future__ import annotations

import operator

import numba.typed
import numpy as np

from lunar_gym.catalogue import load_family
from lunar_gym.core import disturbance as dist
from lunar_gym.core import groundtrack, nbody, trajectory
from lunar_gym.envs import kernels
from lunar_gym.envs.settings import EnvConfig
from lunar_gym.envs.spec import (
    COUNTERS,
    RESET_DRAWS,
    ObservationLayout,
    Termination,
    episode_dtype,
    info_entries,
    observation_entries,
)
from lunar_gym.family_model import FamilyModel
from lunar_gym.navigation import EKF, MeasurementModel
from lunar_gym.perturbations import (
    PAPER_WHITE_PSD,
    BiasAcceleration,
    Disturbance,
    SolarRadiationPressure,
    SunGravity,
    make_disturbance,
)
from lunar_gym.system import CR3BPSystem
from lunar_gym.validation import (
    ParameterError,
    check_choice,
    check_flag,
    check_integer,
    check_number,
)

__all__ = ["Simulator", "ObservationDecoders", "BIAS_SCALE", "FILTER_PSD_FLOOR"]

#: LU/TU^2: the paper's disturbance sigma, the scale of the bias entries of the observation.
BIAS_SCALE = 1e-3
#: The first float column of each field of :data:`RESET_DRAWS`.
_DRAW_COLUMNS = {k: RESET_DRAWS.fields[k][1] // 8 for k in RESET_DRAWS.names}
_TERMINATION_LABELS = np.array([t.label for t in Termination], dtype=object)
#: LU^2/TU^3: the filter's process noise at least (1e-10 of the paper's), so that without a
#: disturbance its covariance does not collapse.
FILTER_PSD_FLOOR = 1e-10 * PAPER_WHITE_PSD


class ObservationDecoders:
    """The decoding helpers both envs offer (they hold their simulator as ``_sim``)."""

    @property
    def observation_layout(self) -> ObservationLayout:
        """The observation's entries, slices and decoders (:class:`~lunar_gym.envs.spec.ObservationLayout`)."""
        return self._sim.observation_layout

    def decode_observation(self, obs) -> np.ndarray:
        """The estimated state(s) (6,) or (N, 6), nondimensional, encoded in observation(s)."""
        layout = self._sim.observation_layout
        return np.concatenate(
            [layout.decode(obs, "position"), layout.decode(obs, "velocity")], axis=-1
        )

    def decode_bias(self, obs) -> np.ndarray:
        """The filter's bias estimate (LU/TU^2) in observation(s) (``estimate_bias=True`` only)."""
        layout = self._sim.observation_layout
        if "bias" not in layout:
            raise ValueError("observations carry a bias estimate only with estimate_bias=True")
        return layout.decode(obs, "bias")

    def decode_control_interval(self, obs):
        """The episode's control interval Ts (TU) encoded in observation(s): scalar or (N,)."""
        return self._sim.observation_layout.decode(obs, "control_interval")[..., 0]

    def decode_time(self, obs):
        """The episode's time (TU from its start, the ephemeris world's epoch) of observation(s):
        scalar or (N,), from the elapsed steps (and the orbit-determination arc before them)."""
        sim = self._sim
        layout = sim.observation_layout
        steps = np.rint(layout.decode(obs, "elapsed")[..., 0]).astype(np.int64)
        steps = steps + sim.config.od_intervals
        schedule = sim.world.schedule if sim.world is not None else np.zeros(0)
        if schedule.size:
            return schedule[np.minimum(steps, schedule.size - 1)]
        return steps * self.decode_control_interval(obs)

    @property
    def world(self):
        """The ephemeris world (:class:`lunar_gym.ephemeris.ReferenceWorld`: the ephemeris, the
        baseline, the decision schedule) with ``truth="ephemeris"``, else None."""
        return self._sim.world


class Simulator:
    """N episodes of the family-keeping problem, advanced together (see the module docstring).

    Attributes
    ----------
    state : record array (N,)
        The episodes' states (:func:`lunar_gym.envs.spec.episode_dtype`): ``state["truth"]`` etc.
    counters : record array (N,)
        Steps, step limits and termination reasons (:data:`lunar_gym.envs.spec.COUNTERS`).
    params : record array (1,)
        The constants the kernels read (:data:`lunar_gym.envs.spec.PARAMS`).
    observation_layout : ObservationLayout
    model, system, disturbance, ekf, measurements
        The objects the simulator is made of.
    """

    def __init__(self, config: EnvConfig, n: int, system: CR3BPSystem | None = None):
        self.config = config
        self.n = check_integer(n, "num_envs", 1)
        s = system or CR3BPSystem.earth_moon()
        self.system = s
        task, est, world = config.task_settings, config.estimator, config.world
        m = load_family(task.family, s, basis=task.basis)
        self.model: FamilyModel = m
        self.disturbance: Disturbance = make_disturbance(world.disturbance)
        #: With a world truth (``"ephemeris"``, ``"bicircular"``), the disturbance's SRP
        #: component (or None): the world's (evaluated along the trajectory with the world's
        #: Sun), so no longer the disturbance's.
        self.srp: SolarRadiationPressure | None = None
        if world.is_world:
            self.disturbance, self.srp = _world_srp(self.disturbance, world.disturbance,
                                                    world.truth)  # fmt: skip
        mean_period = float(np.mean(m.members["period"]))
        # distance to the family in state space: a velocity error counts as the position error it
        # makes over one radian of the orbit (the mean member period / 2 pi, TU)
        self.velocity_weight = mean_period / (2.0 * np.pi)
        # the observation's control interval is relative to this one (TU)
        self.nominal_interval = mean_period / task.impulses_per_rev
        self.measurements = MeasurementModel(s, est.observer, est.range_sigma_km,
                                             est.los_sigma_arcsec)  # fmt: skip
        #: The filter's fixed RK4 substeps per interval and per covariance substep (1 and 1 with
        #: ``filter_model="dopri"``, whose steps are the integrator's).
        self.filter_substeps, self.filter_covariance_stride = est.rk4_steps(m.kind)
        comps = self.disturbance.components
        if est.estimate_bias:  # the bias is a filter state: not process noise
            comps = tuple(c for c in comps if not isinstance(c, BiasAcceleration))
        #: The filter's process noise, LU^2/TU^3 per axis: the disturbance's PSD (the coherent
        #: components' equivalent over the nominal interval), never quite zero.
        self.accel_psd = max(
            Disturbance(comps).filter_psd(s, self.nominal_interval), FILTER_PSD_FLOOR
        )
        self.n_est = 9 if est.estimate_bias else 6
        # one filter for every row; each row passes its own interval at every step
        self.ekf = EKF(
            None, self.filter_substeps, s, self.measurements, accel_psd=self.accel_psd,
            estimate_bias=est.estimate_bias,
            tolerance=(est.filter_tolerance or world.truth_tolerance) if est.adaptive else None,
            covariance_stride=self.filter_covariance_stride,
        )  # fmt: skip
        self.start_range = config.start.chi_window(m, s)
        self._max_steps = task.max_steps
        self.world = self._reference_world()
        self._tracking_arrays()
        self.params = config.pack(self)
        self._p0 = self.ekf.initial_covariance(1)[0]
        self._state_dtype = episode_dtype(self.n_est)
        p = self.params[0]
        xl = np.array([m.libration_point_x, 0.0, 0.0])
        constants = {  # the observation's offsets and scales
            "libration_point": xl,
            "position_scale": float(np.max(np.linalg.norm(m.members["state"][:, :3] - xl, axis=1))),
            "velocity_scale": float(np.max(np.linalg.norm(m.members["state"][:, 3:], axis=1))),
            "tube_radius": float(p["tube"]),
            "dv_max": float(p["dv_max"]),
            "chi_lo": float(p["chi_lo"]),
            "chi_halfwidth": 0.5 * (float(p["chi_hi"]) - float(p["chi_lo"])),
            "half_episode": 0.5 * self._max_steps,
            "nominal_interval": self.nominal_interval,
            "bias_scale": BIAS_SCALE,
        }
        entries = observation_entries(task.observation_entries, est.estimate_bias)
        self.observation_layout = ObservationLayout(entries, constants, self._column)
        self._allocate()

    def _reference_world(self):
        """With a world truth: the :class:`~lunar_gym.ephemeris.ReferenceWorld` (the
        world, and with ``reference="baseline"`` the baseline of the member at the centre of
        ``start_chi_km`` from its apolune crossing, nu = 0); the kernels' arrays in
        ``self._world`` (empty ones for the CR3BP)."""
        cfg, m, world = self.config, self.model, self.config.world
        self._world = kernels.WorldArrays(
            ephemeris=np.zeros(0), baseline=np.zeros((2, trajectory.COLUMNS)),
            schedule=np.zeros(0), models_ephemeris=np.zeros(0),
            measurements=np.zeros((0, groundtrack.TABLE_COLUMNS)),
            tracking=np.zeros(1, dtype=groundtrack.PARAMETERS), perilunes=np.zeros(0),
        )  # fmt: skip
        if not world.is_world:
            return None
        from lunar_gym.ephemeris import reference_world

        if world.baseline:
            chi = 0.5 * (self.start_range[0] + self.start_range[1])  # the baseline member's
            state = m.evaluate(np.array([chi]), np.array([0.0]))[0]
            period = float(m.period(chi))
        else:
            state, period = None, float(np.max(m.members["period"]))
        task = cfg.task_settings
        out = reference_world(world.epoch, state, period, task.revolutions, task.impulses_per_rev,
                              world.baseline, self.system, self.srp, world.truth,
                              world.decision_phase)  # fmt: skip
        eph = out.ephemeris.eph  # the models'; the truth's SRP may be off by a fraction
        if world.srp_error_fraction:
            if self.srp is None:
                raise ParameterError(
                    "srp_error_fraction", world.srp_error_fraction, "0 without an SRP component",
                    "it scales the truth's SRP against the models'",
                )  # fmt: skip
            eph = eph.copy()
            eph[nbody.SRP_ENTRY] *= 1.0 + world.srp_error_fraction
        self._world = self._world._replace(ephemeris=eph, baseline=out.table,
                                           schedule=out.schedule)  # fmt: skip
        return out

    def _tracking_arrays(self) -> None:
        """Ground tracking's and the operations' arrays in ``self._world``: the models' ephemeris
        table (the truth's SRP may differ), the measurement table
        (:func:`lunar_gym.tracking.measurement_table`), the tracking constants and the baseline's
        perilune times; and :attr:`filters`, one filter record per row."""
        cfg, s = self.config, self.system
        g = cfg.estimator.tracking
        #: With ground tracking, each row's filter (Moon-centred ICRF,
        #: :data:`lunar_gym.core.groundtrack.FILTER`).
        self.filters = np.zeros(self.n, dtype=groundtrack.FILTER)
        #: LU: x-z plane crossings closer to the Moon than this are perilunes.
        self.perilune_radius = s.from_km(30_000.0)
        if cfg.mission_info or g is not None:
            perilunes = self.world.perilunes(self.perilune_radius)[0]
            self._world = self._world._replace(perilunes=perilunes)
        if g is None:
            return
        rev = self.world.period / cfg.impulses_per_rev
        if s.from_days(g.cutoff_hours / 24.0) >= rev:
            raise ParameterError(
                "tracking cutoff_hours", g.cutoff_hours,
                f"shorter than the decision interval ({24 * s.to_days(rev):.1f} h)",
                "tracking stops that long before each decision",
            )  # fmt: skip
        if self.disturbance.components:
            raise ParameterError(
                "disturbance", cfg.disturbance, "none but SRP (the world's) with tracking",
                "the truth is propagated from measurement to measurement; the tracking's own "
                "unmodelled acceleration is process_psd_m2s3",
            )  # fmt: skip
        self._world = self._world._replace(
            models_ephemeris=self.world.ephemeris.eph,
            measurements=_measurement_table(g, self.world, s),
            tracking=g.parameters(s, self.world.ephemeris.step_tu),
        )  # fmt: skip

    def _column(self, field: str) -> int:
        """The column of ``field``'s first element in the episode state read as floats; the
        observation's ``"observed"`` is the truth or the estimate."""
        if field == "observed":
            field = "truth" if self.config.observation == "truth" else "est"
        return self._state_dtype.fields[field][1] // 8

    # ------------------------------------------------------------------ state
    def _allocate(self):
        n = self.n
        self.state = np.zeros(n, dtype=self._state_dtype)
        self.state["dt"] = 1.0
        self.counters = np.zeros(n, dtype=COUNTERS)
        self.counters["max_steps"] = 1
        self.disturbances = np.zeros(n, dtype=dist.EPISODE)
        self._obs = np.zeros((n, self.observation_layout.size))
        self._done = np.zeros((n, 2), dtype=bool)
        # per-step inputs, drawn by the step kernel from each row's generator: the white
        # disturbance's normals (3 per hold slot, if any), then the measurement noise
        width = self.disturbance.normals()
        self._inputs = np.zeros((n, width + 3))
        self._gens = self._gens_src = None  # the typed list of the generators (_generators)
        self._draws = np.zeros(n, dtype=RESET_DRAWS)  # a reset's draws (its first rows)
        self._draws_plain = False  # whether all its rows ask for the drawn start (no options)
        # the last of a start's draws made in Python: with the EKF the estimate error and the
        # first noise; with the OD model its first error, with ground tracking the prior's
        cfg = self.config
        self._coast = cfg.od_intervals  # a start's orbit-determination arc, in intervals
        od = cfg.od_errors or cfg.tracking is not None
        col = _DRAW_COLUMNS
        self._draws_last = (col["chi"] if cfg.navigation
                            else col["noise"] if od else col["estimate_error"])  # fmt: skip
        # the episode record of a disturbance whose start draws nothing (None if it draws)
        self._episode_record = (
            None if any(c.draws_at_start for c in self.disturbance.components)
            else self.disturbance.start(np.random.default_rng(0), self.system)
        )  # fmt: skip
        if self._episode_record is not None:
            self.disturbances[:] = self._episode_record
        self._actions = np.zeros((n, 3))  # the actions of a step, as the kernel reads them
        self._views()
        self._info_layout, self._info_cols, self._info_factor = self._info_spec()

    #: What :meth:`_views` makes (again when unpickled): views of the held arrays, the kernels'
    #: records and the compiled kernels.
    _MADE = ("_flat", "_draws_flat", "_draws_start", "_reward", "_reason", "_rows", "_constants",
             "_step_batch", "_step_reset", "_compiled")  # fmt: skip

    def _views(self):
        """The views of the state and inputs the kernels take, and their records
        (:data:`~lunar_gym.envs.kernels.Rows`, :data:`~lunar_gym.envs.kernels.Constants`, the
        step's :data:`~lunar_gym.envs.kernels.Batch`); made again when unpickled."""
        n, width = self.n, self._inputs.shape[1] - 3
        self._flat = self.state.view(np.float64).reshape(n, -1)
        self._draws_flat = self._draws.view(np.float64).reshape(n, -1)
        self._draws_start = self._draws["start"]
        self._reward = self.state["reward"]
        self._reason = self.counters["reason"]
        # (the generators' typed list is set at the first call, _run)
        self._rows = kernels.Rows(
            S=self.state, C=self.counters, Sf=self._flat, obs=self._obs, done=self._done,
            actions=self._actions, gens=None,
            normals=self._inputs[:, :width].reshape(n, width // 3, 3),
            noise=self._inputs[:, width:], disturbance=self.disturbances, filters=self.filters,
        )  # fmt: skip
        layout = self.observation_layout
        self._constants = kernels.Constants(
            params=self.params, ekf_params=self.ekf.params, model=self.model.kernel_data,
            world=self._world, period=self.model.period_spline,
            obs_map=kernels.ObservationMap(layout.source, layout.reference, layout.offset,
                                           layout.scale, layout.shift),
            p0=self._p0, max_steps=self._max_steps,
        )  # fmt: skip
        # a step: every row stepped, none started
        self._step_batch = kernels.Batch(tasks=np.arange(n), n_step=n, draws=self._draws[:0],
                                         n_normals=-1, coast=0)  # fmt: skip
        self._step_reset = None  # the step-and-reset kernels for these records' types (_run)
        self._compiled = {}  # other kernels compiled for their arguments' types (_call)

    def __getstate__(self):
        state = {k: v for k, v in self.__dict__.items() if k not in self._MADE}
        state["_gens"] = state["_gens_src"] = None  # made again from the caller's generators
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._views()

    #: The keys ``reset(options=...)`` understands (see :meth:`reset_rows`).
    RESET_OPTIONS = ("chi_km", "nu", "insertion_error")

    def _start_options(self, options, n: int) -> dict:
        """``reset(options=...)`` as arrays over ``n`` rows: chi (LU, NaN: drawn), nu (NaN:
        drawn), the insertion error's scale."""
        if not options:  # (scalars: the draws' fields take them for every row)
            return {"chi": np.nan, "nu": np.nan, "insertion_scale": 1.0}
        out = {"chi": np.full(n, np.nan), "nu": np.full(n, np.nan), "insertion_scale": np.ones(n)}
        if not isinstance(options, dict):
            raise ParameterError("options", options, "a dict with keys among " +
                                 ", ".join(self.RESET_OPTIONS))  # fmt: skip
        for key in options:
            check_choice(key, "reset option", self.RESET_OPTIONS)
            if key in ("chi_km", "nu") and self.config.reference == "baseline":
                raise ParameterError(
                    "reset option", key, "insertion_error only with reference='baseline'",
                    "episodes start on the baseline",
                )  # fmt: skip
        s, (lo, hi) = self.system, self.model.chi_range

        def per_row(key):
            v = np.broadcast_to(np.asarray(options[key]), (n,)) if key in options else None
            if v is not None and v.shape != (n,):
                raise ParameterError(key, options[key], f"a value or {n} values")
            return v

        chi = per_row("chi_km")
        if chi is not None:
            chi = np.array([check_number(c, "chi_km", s.to_km(lo), s.to_km(hi)) for c in chi])
            out["chi"] = s.from_km(chi)
        nu = per_row("nu")
        if nu is not None:
            out["nu"] = np.array([check_number(v, "nu") for v in nu])
        flag = per_row("insertion_error")
        if flag is not None:
            out["insertion_scale"] = np.array([1.0 if check_flag(f, "insertion_error") else 0.0
                                               for f in flag])  # fmt: skip
        return out

    def reset_rows(self, rows, rngs, options: dict | None = None) -> None:
        """Start new episodes in ``rows``, drawing from ``rngs[i]`` for row i.

        Row i draws, in this order: chi and nu (uniform), the insertion error, the disturbance's
        episode draws, the initial estimate error and the noise of the first measurement set
        (:data:`lunar_gym.envs.spec.RESET_DRAWS`); the numerics then run batched, the
        orbit-determination arc (``od_intervals`` coasted intervals before the first decision)
        included. ``options`` (``reset(options=...)``) may set the start: ``chi_km`` (within the
        family's range) and ``nu`` (radians) instead of the drawn ones, ``insertion_error``
        False to start on the family point; each a value, or one per row. The draws are made
        either way.
        """
        rows = np.ascontiguousarray(rows, dtype=np.int64)
        self._start(rows, 0, rngs, options)

    def step_restart(self, actions: np.ndarray, rngs, restart: np.ndarray):
        """:meth:`step` of the rows not in ``restart`` (a mask over the rows) and, in the same
        kernel call, new episodes in those of ``restart`` (as :meth:`reset_rows` starts them,
        their actions unused): what a vector env's autoreset asks. Returns :meth:`step`'s arrays,
        the restarted rows' being their new episodes' (not ended, their reward that of the
        start)."""
        self._actions[...] = actions
        tasks = np.argsort(restart, kind="stable")  # the rows stepped, then the restarted, in order
        self._start(tasks, self.n - np.count_nonzero(restart), rngs, None)
        return self._outcome()

    def _reset_draws(self, rows: np.ndarray, rngs, options) -> tuple[np.ndarray, int]:
        """The draws of new episodes in ``rows`` (see :meth:`reset_rows`), records of
        ``RESET_DRAWS`` in the held buffer's first rows, and how many normals the kernel draws
        into each (-1: all drawn here).

        With a disturbance whose components draw nothing at the start, every episode has the same
        disturbance record (made once, for every row) and the kernel makes the draws from each
        row's generator (``lunar_gym.envs.kernels._draw_start``, numpy's bits); otherwise
        they are made here, the disturbance's own draws between the dispersion and the estimate
        error.
        """
        draws, flat, starts = self._draws[: rows.size], self._draws_flat, self._draws_start
        if options or not self._draws_plain:  # (else every held row has the drawn start already)
            target = draws if options else self._draws
            for key, values in self._start_options(options, rows.size).items():
                target[key] = values
            self._draws_plain = not options
        col = _DRAW_COLUMNS
        disp, est_end, last = col["dispersion"], col["estimate_error"], self._draws_last
        if self._episode_record is not None:
            return draws, last - disp
        for r, i in enumerate(rows.tolist()):
            rng = rngs[i]
            rng.random(out=starts[r])  # chi, nu: uniform(lo, hi) in the kernel
            rng.standard_normal(out=flat[r, disp:est_end])
            self.disturbances[i] = self.disturbance.start(rng, self.system)
            if last > est_end:  # the estimate error, then the first measurement's noise
                rng.standard_normal(out=flat[r, est_end:last])
        return draws, -1

    def _start(self, tasks: np.ndarray, n_step: int, rngs, options) -> None:
        """Step ``tasks[:n_step]`` and start episodes in ``tasks[n_step:]`` (their draws by
        :meth:`_reset_draws`), in one kernel call."""
        draws, n_normals = self._reset_draws(tasks[n_step:], rngs, options)
        batch = kernels.Batch(tasks, n_step, draws, n_normals, self._coast)
        failed = self._run(batch, rngs)
        if failed >= 0:
            raise FloatingPointError(f"the filter's first update failed in row {failed}")

    def _run(self, batch: kernels.Batch, rngs) -> int:
        """``batch`` (:data:`~lunar_gym.envs.kernels.Batch`) in one kernel call
        (:class:`~lunar_gym.envs.kernels.StepReset`), each row drawing from ``rngs[i]``; the
        kernels held compiled for the records' types, which are fixed when the simulator is made.
        Returns the kernel's failed row (-1: none)."""
        gens = self._generators(rngs)
        if self._rows.gens is not gens:
            self._rows = self._rows._replace(gens=gens)
        if self._step_reset is None:
            self._step_reset = kernels.StepReset(batch, self._rows, self._constants)
        return self._step_reset(batch, self._rows, self._constants)

    def _call(self, kernel, args):
        """``kernel(*args)`` through its specialisation for the types of ``args``, compiled (or
        loaded from numba's cache) at the first call and held: for arguments whose types are
        fixed when the simulator is made, without numba's per-call type dispatch."""
        compiled = self._compiled.get(kernel)
        if compiled is None:
            compiled = self._compiled[kernel] = kernels.specialised(kernel, args)
        return compiled(*args)

    def _generators(self, rngs) -> numba.typed.List:
        """``rngs`` as the numba typed list the step kernel draws from (the same generator
        objects: their states advance), made again only when a generator was replaced."""
        held, src = self._gens, self._gens_src
        # (the Python list's length: the typed list's costs a call)
        if held is None or len(src) != len(rngs) or not all(map(operator.is_, src, rngs)):
            self._gens_src = list(rngs)
            held = self._gens = numba.typed.List(self._gens_src)
        return held

    def step(self, actions: np.ndarray, rngs):
        """Advance every row by one interval with finite ``actions`` (N, 3), drawing from
        ``rngs[i]`` for row i (:meth:`step_restart` starts some rows afresh instead). Returns
        (reward, terminated, truncated) arrays over all rows.
        """
        self._actions[...] = actions
        self._run(self._step_batch, rngs)
        return self._outcome()

    def _outcome(self):
        """(reward, terminated, truncated) arrays over all rows, as of the last kernel call."""
        return self._reward.copy(), self._done[:, 0].copy(), self._done[:, 1].copy()

    def step_row(self, action: np.ndarray, rng) -> tuple[float, bool, bool]:
        """:meth:`step` of a one-row simulator (the single env's) with the finite ``action`` (3),
        drawing from ``rng``: (reward, terminated, truncated) as Python scalars."""
        if self.n != 1:
            raise ValueError(f"step_row steps a one-row simulator; this one has {self.n} rows")
        self._actions[0] = action
        self._run(self._step_batch, (rng,))
        done = self._done
        return float(self._reward[0]), bool(done[0, 0]), bool(done[0, 1])

    # ------------------------------------------------------------ observations
    @property
    def obs_size(self) -> int:
        """Entries of an observation (19, or 22 with the bias estimate)."""
        return self.observation_layout.size

    def observations(self) -> np.ndarray:
        """(N, obs_size) float32 observations (see the env manual), as of the last step or reset."""
        return self._obs.astype(np.float32)

    def observation_row(self, i: int) -> np.ndarray:
        """Row i of :meth:`observations` (the single env's), converting that row only."""
        return self._obs[i].astype(np.float32)

    def _info_spec(self):
        """The ``info`` entries as columns of one block: [(key, column or slice, matrix shape or
        None)], the state's float columns and their unit factors."""
        s, k = self.system, self.n_est
        unit = {"": 1.0, "km": s.length_unit_km, "mps": s.velocity_unit_kms * 1e3,
                "days": s.time_unit_days, "h": 24.0 * s.time_unit_days}  # fmt: skip
        layout, cols, factor = [], [], []
        baseline = self.config.reference == "baseline"
        for key, field, first, size, u in info_entries(self.config.estimate_bias, baseline,
                                                       self.config.mission_info):  # fmt: skip
            c0 = self._column(field)
            if isinstance(size, tuple):  # a diagonal block of the covariance
                c = [
                    c0 + (first + a) * k + first + b for a in range(size[0]) for b in range(size[1])
                ]
            else:
                c = [c0 + first + j for j in range(size)]
            start = len(cols)
            index = start if size == 1 else slice(start, start + len(c))
            layout.append((key, index, size if isinstance(size, tuple) else None))
            cols += c
            factor += [unit[u]] * len(c)
        return layout, np.array(cols, dtype=np.int64), np.array(factor)

    def _info_block(self) -> np.ndarray:
        """The ``info`` entries of every row, one row of the columns in ``_info_spec`` each (the
        gather kernel compiled for these arguments' types, which are fixed, called directly)."""
        args = (self._flat, self._info_cols, self._info_factor,
                np.empty((self.n, self._info_cols.size)))  # fmt: skip
        self._call(kernels.gather, args)
        return args[3]

    def infos(self) -> dict:
        """``info`` entries of every row as arrays (one entry per row; see the env manual)."""
        block = self._info_block()
        info = {
            key: block[:, c] if shape is None else block[:, c].reshape(self.n, *shape)
            for key, c, shape in self._info_layout
        }
        info["termination"] = _TERMINATION_LABELS[self._reason]
        return info

    def info_row(self, i: int) -> dict:
        """``info`` of row i (the single env's): numpy scalars and arrays."""
        b = self._info_block()[i]
        info = {
            key: b[c] if shape is None else b[c].reshape(shape)
            for key, c, shape in self._info_layout
        }
        info["termination"] = _TERMINATION_LABELS[self._reason[i]]
        return info


_TABLES: dict = {}  # the measurement tables of this process, by settings and world


def _measurement_table(settings, world, system) -> np.ndarray:
    """:func:`lunar_gym.tracking.measurement_table` over the world's decision schedule, made once
    per process for the same settings and world (the arrays are only read)."""
    from lunar_gym.tracking import measurement_table

    key = (settings, id(world))
    if key not in _TABLES:
        _TABLES[key] = (world, measurement_table(settings, world, system, world.schedule[-1]))
    return _TABLES[key][1]


def _world_srp(disturbance: Disturbance, name, truth
               ) -> tuple[Disturbance, SolarRadiationPressure | None]:  # fmt: skip
    """The disturbance without its SRP component, and that component (or None), for a world
    truth; the bicircular Sun component is refused there (the world has its Sun already)."""
    srp = None
    rest = []
    for c in disturbance.components:
        if isinstance(c, SunGravity):
            raise ParameterError(
                "disturbance", name, f"no bicircular Sun component with truth={truth!r}",
                "the world has its Sun already",
            )  # fmt: skip
        if isinstance(c, SolarRadiationPressure):
            srp = c
        else:
            rest.append(c)
    return Disturbance(tuple(rest), disturbance.name), srp
