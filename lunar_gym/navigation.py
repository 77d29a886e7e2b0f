"""Measurement models (range and line of sight) and the extended Kalman filter, for batches of envs.

All quantities are nondimensional (LU, TU, VU, LU/TU^2; rotating frame), except the arguments people
set, which carry their unit in their name (``range_sigma_km``, ``los_sigma_arcsec``). Everything works
on batches: a leading dimension N (N = 1 for a single env). These objects validate and hold the
settings; the arithmetic is the kernels' (:mod:`lunar_gym.core.measurement`,
:mod:`lunar_gym.core.ekf`), the same the environment's step kernel runs, and element i of a batch is
bit for bit the result of a batch of one with the same inputs.

Measurements
------------
One set per control interval from an observer fixed in the rotating frame (the Moon's centre by
default): the range ``rho = |r - r_o|`` and the line-of-sight unit vector u = (r - r_o) / rho, stored as
``z = [rho, ux, uy, uz]`` (LU, unit vector). The LOS residual is expressed in a tangent-plane basis
(e1, e2) orthonormal to the *predicted* u (:func:`tangent_basis`), which has no singularity anywhere
on the sphere (unlike azimuth and elevation at the poles)::

    residual = [rho_meas - rho_pred, e1 . u_meas, e2 . u_meas]       (small-angle, radians)
    H        = [[u^T, 0], [e1^T (I - u u^T) / rho, 0], [e2^T (I - u u^T) / rho, 0]]
    R        = diag(sigma_rho^2, sigma_theta^2, sigma_theta^2)

Filter
------
:class:`EKF` estimates ``[x, y, z, vx, vy, vz]`` or, with ``estimate_bias=True``, also a constant
acceleration bias ``[bx, by, bz]`` (LU/TU^2) that the dynamics add. The time update runs RK4
substeps (``substeps`` fixed steps per interval: the filter's own prediction model, not the truth's
integrator) and the shared variational RK4 substep over every ``covariance_stride`` of them; the
covariance follows the discrete model with white acceleration of power spectral density
``accel_psd`` per axis (LU^2/TU^3), held constant over each covariance substep, so the process
noise over an interval does not depend on the substeps (see :mod:`lunar_gym.core.ekf`). The
measurement update uses the Joseph form and returns the normalised innovation squared (NIS, 3
degrees of freedom).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import numpy as np

from lunar_gym.core import ekf as kernels
from lunar_gym.core import linalg, measurement
from lunar_gym.core.dopri import TOLERANCE_RANGE
from lunar_gym.perturbations import PAPER_WHITE_PSD
from lunar_gym.system import CR3BPSystem
from lunar_gym.validation import (
    ParameterError,
    check_array,
    check_choice,
    check_flag,
    check_integer,
    check_number,
)

__all__ = ["MeasurementModel", "EKF", "tangent_basis", "nees", "OBSERVERS"]

log = logging.getLogger(__name__)

#: Named observer sites; any 3-vector (LU, rotating frame) is accepted too.
OBSERVERS = ("moon", "earth")

_ARCSEC = math.pi / 648_000.0

#: What each status of :class:`lunar_gym.core.ekf.Status` means, and the exception it raises.
_MESSAGES = {
    kernels.Status.BAD_X: (ValueError, "x must be finite"),
    kernels.Status.BAD_P: (
        ValueError,
        f"P must be finite and symmetric (to {kernels.SYMMETRY_RTOL:g} relative)",
    ),
    kernels.Status.NOT_PD: (ValueError, "P must be positive definite"),
    kernels.Status.BAD_Z: (ValueError, "z must be finite"),
    kernels.Status.BAD_Z_GEOMETRY: (
        ValueError,
        f"z must be [range > 0 (LU), unit LOS vector (norm 1 within {measurement.UNIT_TOL:g})]",
    ),
    kernels.Status.AT_OBSERVER: (ValueError, "the position coincides with the observer (range 0)"),
    kernels.Status.S_NOT_PD: (
        FloatingPointError,
        "innovation covariance S is not positive definite",
    ),
    kernels.Status.NONFINITE_OUT: (
        FloatingPointError,
        "the filter produced a non-finite or non-positive-definite result (divergence, or a "
        "trajectory through a primary?)",
    ),
    kernels.Status.PREDICT_FAILED: (
        FloatingPointError,
        "the adaptive prediction failed (a trajectory through a primary?)",
    ),
}


def _batch(arr, name: str, widths: tuple) -> np.ndarray:
    """arr as a C-contiguous float64 array of shape (N, w), w in ``widths``, all finite."""
    a = check_array(arr, name, finite=False)
    if a.ndim != 2 or a.shape[1] not in widths:
        want = " or ".join(f"(N, {w})" for w in widths)
        raise ParameterError(
            name, a, f"of shape {want} (a batch; N = 1 for one)", got=f"shape {a.shape}"
        )
    return check_array(a, name)


def tangent_basis(u) -> tuple[np.ndarray, np.ndarray]:
    """The deterministic tangent basis (e1, e2) at unit vectors u.

    Parameters
    ----------
    u : array (N, 3)
        Unit vectors (normalised here).

    Returns
    -------
    e1, e2 : arrays (N, 3)
        Orthonormal, orthogonal to u, (e1, e2, u) right-handed. e1 is the z axis projected on the
        tangent plane and normalised ("north"), or the x axis where ``|u_z| >= 0.9``; the basis is
        defined and smooth everywhere, poles included, except across the cone ``|u_z| = 0.9``
        (:func:`lunar_gym.core.measurement.tangent_basis`).
    """
    a = _batch(u, "u", (3,))
    norm = np.linalg.norm(a, axis=1)
    if not np.all(norm > 0):
        raise ParameterError("u", a, "non-zero vectors", got="a zero vector")
    a = a / norm[:, None]
    e1 = np.empty_like(a)
    e2 = np.empty_like(a)
    for i, (u0, u1, u2) in enumerate(a):
        b = measurement.tangent_basis(u0, u1, u2)
        e1[i], e2[i] = b[:3], b[3:]
    return e1, e2


# ------------------------------------------------------------------------------ public objects
class MeasurementModel:
    """Range and line of sight from an observer fixed in the rotating frame.

    Parameters
    ----------
    system : CR3BPSystem, optional
        The system (mu places the named observers; LU converts the range noise). Default: the paper's
        Earth-Moon system.
    observer : {"moon", "earth"} or array (3,)
        Observer position: the Moon's centre (1 - mu, 0, 0) (default), the Earth's (-mu, 0, 0), or any
        point of the rotating frame in LU.
    range_sigma_km : float
        Standard deviation of the range noise, km (default 1 km).
    los_sigma_arcsec : float
        Standard deviation of the line-of-sight noise per tangent axis, arcsec (default 10 arcsec).

    Attributes
    ----------
    observer_position : array (3,)
        Observer position, LU.
    range_sigma : float
        Range noise, LU.
    los_sigma : float
        LOS noise, rad.
    R : array (3, 3)
        Covariance of the residual [range (LU), e1 . u (rad), e2 . u (rad)].
    """

    def __init__(
        self,
        system: CR3BPSystem | None = None,
        observer: str | Sequence[float] = "moon",
        range_sigma_km: float = 1.0,
        los_sigma_arcsec: float = 10.0,
    ) -> None:
        system = CR3BPSystem.earth_moon() if system is None else system
        if not isinstance(system, CR3BPSystem):
            raise ParameterError("system", system, "a CR3BPSystem")
        self.system = system
        if isinstance(observer, str):
            check_choice(observer, "observer", OBSERVERS)
            pos = system.secondary_position if observer == "moon" else system.primary_position
            self.observer = observer
        else:
            allowed = "'moon', 'earth' or a finite 3-vector in LU"
            try:
                pos = np.array(observer, dtype=np.float64)
            except (TypeError, ValueError):
                raise ParameterError("observer", observer, allowed) from None
            if pos.shape != (3,) or not np.all(np.isfinite(pos)):
                raise ParameterError("observer", observer, allowed)
            self.observer = tuple(pos.tolist())
        self.observer_position = np.ascontiguousarray(pos, dtype=np.float64)
        self.range_sigma_km = check_number(range_sigma_km, "range_sigma_km", 0, lo_open=True)
        self.los_sigma_arcsec = check_number(los_sigma_arcsec, "los_sigma_arcsec", 0, lo_open=True)
        self.range_sigma = float(system.from_km(self.range_sigma_km))
        self.los_sigma = self.los_sigma_arcsec * _ARCSEC
        self.R = np.diag([self.range_sigma**2, self.los_sigma**2, self.los_sigma**2])

    def __repr__(self) -> str:
        return (
            f"MeasurementModel(observer={self.observer!r}, range_sigma_km={self.range_sigma_km}, "
            f"los_sigma_arcsec={self.los_sigma_arcsec}, system={self.system.name!r})"
        )

    def _states(self, states, name):
        return _batch(states, name, (6, 9))

    def _at_observer(self, row, name):
        raise ParameterError(
            f"{name}[{row}]",
            "a position at the observer",
            f"away from the observer {self.observer!r}",
        )

    def measure(self, truth, noise) -> np.ndarray:
        """Simulated measurements of the true states.

        Parameters
        ----------
        truth : array (N, 6) or (N, 9)
            True states (position LU first; extra columns ignored).
        noise : array (N, 3)
            Standard normal draws, made by the caller with its Generator: range, then the two tangent
            axes at the true LOS.

        Returns
        -------
        z : array (N, 4)
            ``[rho + sigma_rho n0, unit(u + sigma_theta (n1 f1 + n2 f2))]``: range in LU and the
            measured LOS unit vector, (f1, f2) the :func:`tangent_basis` at the true u.
        """
        s = self._states(truth, "truth")
        w = _batch(noise, "noise", (3,))
        if w.shape[0] != s.shape[0]:
            raise ParameterError(
                "noise", w, f"of shape ({s.shape[0]}, 3) like truth", got=f"shape {w.shape}"
            )
        out = np.empty((s.shape[0], 4))
        bad = measurement.simulate_rows(
            s, w, self.observer_position, self.range_sigma, self.los_sigma, out
        )
        if bad >= 0:
            self._at_observer(bad, "truth")
        return out

    def _valid_z(self, z, n_rows):
        zz = _batch(z, "z", (4,))
        if zz.shape[0] != n_rows:
            raise ParameterError("z", zz, f"of shape ({n_rows}, 4)", got=f"shape {zz.shape}")
        bad = measurement.check_measurement_rows(zz)
        if bad >= 0:
            raise ParameterError(
                f"z[{bad}]", zz[bad].tolist(), "[range > 0 (LU), unit LOS vector]",
                f"norm 1 within {measurement.UNIT_TOL:g}",
            )  # fmt: skip
        return zz

    def residual(self, states, z) -> np.ndarray:
        """Innovation of measurements z against predicted states, in the predicted tangent plane.

        Parameters
        ----------
        states : array (N, 6) or (N, 9)
            Predicted states.
        z : array (N, 4)
            Measurements ``[rho (LU), u (unit)]``.

        Returns
        -------
        array (N, 3)
            ``[rho_meas - rho_pred (LU), e1 . u_meas (rad), e2 . u_meas (rad)]`` with (e1, e2) the
            :func:`tangent_basis` at the predicted LOS.
        """
        s = self._states(states, "states")
        zz = self._valid_z(z, s.shape[0])
        res = np.empty((s.shape[0], 3))
        jac = np.empty((s.shape[0], 3, 6))
        bad = measurement.residual_jacobian_rows(s, zz, self.observer_position, res, jac)
        if bad >= 0:
            self._at_observer(bad, "states")
        return res

    def jacobian(self, states) -> np.ndarray:
        """H = d(predicted measurement)/d(state), shape (N, 3, 6) (columns for x, y, z, vx, vy, vz).

        Rows: range (LU/LU), e1 and e2 components of the LOS (rad/LU); zero on the velocity columns.
        """
        s = self._states(states, "states")
        res = np.empty((0, 3))
        jac = np.empty((s.shape[0], 3, 6))
        bad = measurement.residual_jacobian_rows(
            s, np.empty((0, 4)), self.observer_position, res, jac
        )
        if bad >= 0:
            self._at_observer(bad, "states")
        return jac


class EKF:
    """Extended Kalman filter for the CR3BP with range and LOS measurements, on batches.

    Configure once; then call :meth:`step` (or :meth:`predict` and :meth:`update`) every control
    interval with the current estimates. The filter holds no per-episode state: estimates and
    covariances go in and come out as arrays, so one EKF serves any batch size.

    Parameters
    ----------
    dt : float or None
        Control interval, TU (> 0), the default of every call; None: each call gives its own
        (``dt=`` of :meth:`step` and :meth:`predict`, e.g. one per row of a batch).
    substeps : int
        RK4 substeps per interval (>= 1): the filter's prediction model (the env's truth is
        integrated to its own tolerance, see ``filter_substeps`` in the env manual); 1 with a
        ``tolerance``.
    system : CR3BPSystem, optional
        Mass parameter and units; default the paper's Earth-Moon system.
    measurements : MeasurementModel, optional
        Default ``MeasurementModel(system)`` (Moon-centred observer, 1 km, 10 arcsec). Must use the
        same ``system``.
    accel_psd : float
        Process noise: white acceleration of this power spectral density per axis, LU^2/TU^3, held
        constant over each covariance substep (variance accel_psd / H for one of H TU). Default the
        paper's, :data:`lunar_gym.perturbations.PAPER_WHITE_PSD` (8.22e-9 m^2/s^3). Match it to the
        truth's disturbance (:meth:`lunar_gym.perturbations.Disturbance.filter_psd`).
    estimate_bias : bool
        Add a constant acceleration bias (LU/TU^2) to the state (9 states) and to the model dynamics.
    bias_walk_psd : float
        Random walk of the bias: the power spectral density of its rate, LU^2/TU^5 per axis
        (variance bias_walk_psd * H per covariance substep of H TU; default 0: a constant).
    p0 : float
        Initial variance of each of the 6 position/velocity states, nondimensional (LU^2, VU^2;
        default 1e-6, the paper's P0 = 1e-6 I6).
    bias_sigma0 : float
        Initial standard deviation of each bias component, LU/TU^2 (default 1e-3).
    tolerance : float or None
        With a tolerance (in :data:`lunar_gym.core.dopri.TOLERANCE_RANGE`), the prediction is the
        Dormand-Prince pair to it over each interval instead of RK4 substeps, the covariance
        propagated over its accepted steps with the same noise per step (:mod:`lunar_gym.core.ekf`):
        accurate where RK4 would need hundreds of substeps (an NRHO's perilune), and cheaper there.
    covariance_stride : int
        RK4 substeps per covariance substep (>= 1; default 1, the covariance over every substep):
        the transition matrix and the process noise are made over this many substeps at a time,
        the last covariance substep of an interval shorter if the stride does not divide the
        substeps. The state is the same whatever the stride; the covariance differs from the
        stride-1 one by what :mod:`lunar_gym.core.ekf` measures, for a time update that costs
        about a stride-th of the variational steps (the env runs 4, see ``filter_covariance_stride``
        in its manual). 1 with a ``tolerance``.

    Raises
    ------
    ValueError
        At construction for bad settings; at every call for arrays of the wrong shape, non-finite
        values, non-symmetric or non-positive-definite P, malformed z, or a position at the observer.
    FloatingPointError
        When a step produces a non-finite result or loses positive definiteness.

    Examples
    --------
    >>> import numpy as np
    >>> ekf = EKF(dt=0.165, substeps=50)
    >>> truth = np.array([[1.1649, 0.0, -0.1115, 0.0, -0.2019, 0.0]])
    >>> x, P = ekf.initial_estimate(truth, np.random.default_rng(0))
    >>> z = ekf.measurements.measure(truth, np.zeros((1, 3)))
    >>> x, P, nis = ekf.step(x, P, z)
    >>> x.shape, P.shape, nis.shape
    ((1, 6), (1, 6, 6), (1,))
    """

    #: Batches at least this large run the parallel (prange) kernel; both kernels run the same
    #: per-element function, so the choice never changes a bit.
    parallel_threshold = 4

    def __init__(
        self,
        dt: float | None,
        substeps: int,
        system: CR3BPSystem | None = None,
        measurements: MeasurementModel | None = None,
        accel_psd: float = PAPER_WHITE_PSD,
        estimate_bias: bool = False,
        bias_walk_psd: float = 0.0,
        p0: float = 1e-6,
        bias_sigma0: float = 1e-3,
        tolerance: float | None = None,
        covariance_stride: int = 1,
    ) -> None:
        system = CR3BPSystem.earth_moon() if system is None else system
        if not isinstance(system, CR3BPSystem):
            raise ParameterError("system", system, "a CR3BPSystem")
        measurements = MeasurementModel(system) if measurements is None else measurements
        if not isinstance(measurements, MeasurementModel):
            raise ParameterError("measurements", measurements, "a MeasurementModel")
        if measurements.system != system:
            raise ParameterError(
                "measurements.system", f"{measurements.system.name}, mu={measurements.system.mu}",
                f"equal to system ({system.name}, mu={system.mu})",
            )  # fmt: skip
        self.system = system
        self.measurements = measurements
        self.dt = None if dt is None else check_number(dt, "dt", 0, lo_open=True)
        self.substeps = check_integer(substeps, "substeps", 1)
        self.accel_psd = check_number(accel_psd, "accel_psd", 0)
        self.estimate_bias = check_flag(estimate_bias, "estimate_bias")
        self.bias_walk_psd = check_number(bias_walk_psd, "bias_walk_psd", 0)
        self.p0 = check_number(p0, "p0", 0, lo_open=True)
        self.bias_sigma0 = check_number(bias_sigma0, "bias_sigma0", 0, lo_open=True)
        if tolerance is not None:
            check_number(tolerance, "tolerance", *TOLERANCE_RANGE)
            if self.substeps != 1:
                raise ParameterError(
                    "substeps", substeps, "1 with a tolerance (the steps are the integrator's)"
                )
        self.tolerance = None if tolerance is None else float(tolerance)
        self.covariance_stride = check_integer(covariance_stride, "covariance_stride", 1)
        if tolerance is not None and self.covariance_stride != 1:
            raise ParameterError(
                "covariance_stride", covariance_stride,
                "1 with a tolerance (the covariance follows the integrator's steps)",
            )  # fmt: skip
        self.n_states = 9 if self.estimate_bias else 6
        #: The kernels' parameters (one :data:`lunar_gym.core.ekf.PARAMS` record), what the
        #: environment's step kernel runs the filter with.
        self.params = kernels.parameters(
            system.mu, self.accel_psd, self.bias_walk_psd, measurements.range_sigma,
            measurements.los_sigma, measurements.observer_position, self.tolerance or 0.0,
            self.covariance_stride,
        )  # fmt: skip
        self._no_z = np.zeros((1, 4))
        log.debug(
            "EKF: %d states, dt %s TU in %d substeps, accel PSD %.3g m^2/s^3, %r",
            self.n_states, self.dt, self.substeps,
            self.accel_psd * system.acceleration_psd_unit_m2ps3, measurements,
        )  # fmt: skip

    def __repr__(self) -> str:
        return (
            f"EKF(dt={self.dt}, substeps={self.substeps}, tolerance={self.tolerance}, "
            f"covariance_stride={self.covariance_stride}, "
            f"accel_psd={self.accel_psd}, "
            f"estimate_bias={self.estimate_bias}, bias_walk_psd={self.bias_walk_psd}, "
            f"p0={self.p0}, bias_sigma0={self.bias_sigma0}, measurements={self.measurements!r})"
        )

    # --------------------------------------------------------------------------- initial state
    def initial_covariance(self, n: int = 1) -> np.ndarray:
        """P0 for a batch of n: diag(p0 I6[, bias_sigma0^2 I3]), shape (n, n_states, n_states)."""
        d = np.full(self.n_states, self.p0)
        d[6:] = self.bias_sigma0**2
        return np.repeat(np.diag(d)[None], n, axis=0)

    def initial_estimate(self, truth, rng) -> tuple[np.ndarray, np.ndarray]:
        """Initial estimates drawn around the truth: x0 ~ N(truth, p0 I6), bias estimate 0.

        Parameters
        ----------
        truth : array (N, 6)
            True states, nondimensional.
        rng : numpy.random.Generator or sequence of N Generators
            One Generator draws the (N, 6) normals in one call; a sequence draws row i from
            generator i (6 normals each), so a vector env matches N single envs bit for bit.

        Returns
        -------
        x0 : array (N, n_states)
        P0 : array (N, n_states, n_states)
        """
        t = _batch(truth, "truth", (6,))
        n = t.shape[0]
        if isinstance(rng, np.random.Generator):
            w = rng.standard_normal((n, 6))
        elif isinstance(rng, Sequence) and all(isinstance(g, np.random.Generator) for g in rng):
            if len(rng) != n:
                raise ParameterError("rng", rng, f"{n} Generators (one per row)", got=f"{len(rng)}")
            w = np.stack([g.standard_normal(6) for g in rng])
        else:
            raise ParameterError(
                "rng", rng, "a numpy.random.Generator or a sequence of them", got=str(type(rng))
            )
        x0 = np.zeros((n, self.n_states))
        x0[:, :6] = t + math.sqrt(self.p0) * w
        return x0, self.initial_covariance(n)

    # -------------------------------------------------------------------------------- stepping
    def _run(self, x, P, z, dt, mode):
        # lean checks of shapes on the hot path (values are the kernel's to check: it reports)
        n = self.n_states
        xa = np.ascontiguousarray(x, dtype=np.float64)
        if xa.ndim != 2 or xa.shape[1] != n:
            raise ParameterError(
                "x", xa, f"of shape (N, {n}) for this {n}-state filter (a batch; N = 1 for one)",
                got=f"shape {xa.shape}",
            )  # fmt: skip
        m = xa.shape[0]
        Pa = np.ascontiguousarray(P, dtype=np.float64)
        if Pa.shape != (m, n, n):
            raise ParameterError("P", Pa, f"of shape ({m}, {n}, {n})", got=f"shape {Pa.shape}")
        if z is None:
            za = self._no_z if m == 1 else np.zeros((m, 4))
        else:
            za = np.ascontiguousarray(z, dtype=np.float64)
            if za.shape != (m, 4):
                raise ParameterError("z", za, f"of shape ({m}, 4)", got=f"shape {za.shape}")
        if not mode & kernels.MODE_PREDICT:
            hs = np.zeros(m)
        elif dt is None and self.dt is not None:
            hs = np.full(m, self.dt / self.substeps)
        else:
            d = np.asarray(dt, dtype=np.float64)
            if dt is None or d.shape not in ((), (m,)) or not np.all(np.isfinite(d) & (d > 0)):
                raise ParameterError(
                    "dt", dt, f"a number > 0 (TU) or ({m},) of them (this EKF has no default)"
                    if self.dt is None else f"a number > 0 (TU) or ({m},) of them",
                )  # fmt: skip
            hs = np.full(m, d) / self.substeps
        xo = np.empty_like(xa)
        Po = np.empty_like(Pa)
        nis = np.empty(m)
        status = np.empty(m, dtype=np.int64)
        run = kernels.filter_rows_parallel if m >= self.parallel_threshold else kernels.filter_rows
        if run(xa, Pa, za, self.params, hs, self.substeps, mode, xo, Po, nis, status):
            rows = np.flatnonzero(status)
            exc, msg = _MESSAGES[kernels.Status(int(status[rows[0]]))]
            raise exc(f"{msg}; row(s) {rows[:5].tolist()}")
        return xo, Po, nis

    def step(self, x, P, z, dt=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Predict over one interval, then update with the measurements taken at its end.

        Parameters
        ----------
        x : array (N, n_states)
            Estimates at the start of the interval (after the impulse), nondimensional.
        P : array (N, n_states, n_states)
            Their covariances (symmetric positive definite).
        z : array (N, 4)
            Measurements at the end of the interval, ``[range (LU), LOS unit vector]``.
        dt : float or array (N,), optional
            Interval length per row, TU (default the constructor's ``dt``), e.g. for envs on orbits
            of different periods in one batch; always ``substeps`` substeps.

        Returns
        -------
        x : array (N, n_states)
            Updated estimates.
        P : array (N, n_states, n_states)
            Updated covariances (Joseph form, symmetric).
        nis : array (N,)
            Normalised innovation squared, 3 degrees of freedom.
        """
        return self._run(x, P, z, dt, kernels.MODE_STEP)

    def predict(self, x, P, dt=None) -> tuple[np.ndarray, np.ndarray]:
        """Time update over one interval (``dt`` as in :meth:`step`).

        Returns (x (N, n_states), P (N, n_states, n_states)).
        """
        xo, Po, _ = self._run(x, P, None, dt, kernels.MODE_PREDICT)
        return xo, Po

    def update(self, x, P, z) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Measurement update only (no propagation): returns (x, P, nis) as :meth:`step`."""
        return self._run(x, P, z, None, kernels.MODE_UPDATE)

    def iterated_update(self, x, P, z):
        """The iterated EKF's measurement update (Gauss-Newton on the measurement, the prior fixed):
        for a prior so wide that one linearisation is poor, as the paper's P0 = 1e-6 I6 is
        (384 km and 1 m/s), where a plain update leaves tens of km of error near the Moon.

        x_{i+1} = x0 + K_i (r_i - H_i (x0 - x_i)), K_i = P0 H_i^T (H_i P0 H_i^T + R)^-1, with r_i
        and H_i the residual and Jacobian at x_i, for at most 10 relinearisations or until the step
        is below 1e-12; the covariance is the Joseph form at the last linearisation. Returns
        (x, P, nis) as :meth:`update` (the NIS of the prior). The same kernel as every update.
        """
        return self._run(x, P, z, None, kernels.MODE_UPDATE | kernels.MODE_ITERATE)


def nees(x_est, P, truth) -> np.ndarray:
    """Normalised estimation error squared, e^T P^-1 e with e = x_est - truth, per row.

    Parameters
    ----------
    x_est : array (N, n)
        Estimates, n >= 6.
    P : array (N, n, n)
        Their covariances.
    truth : array (N, m)
        True values of the first m states: m = 6 (position and velocity; the NEES then has 6
        degrees of freedom) or m = n (e.g. with the true bias appended for a 9-state filter).

    Returns
    -------
    array (N,)
        NEES over the first m states, using the marginal covariance P[:m, :m]
        (:func:`lunar_gym.core.linalg.nees`, the kernel the environment reports).
    """
    x = check_array(x_est, "x_est")
    if x.ndim != 2 or x.shape[1] < 6:
        raise ParameterError("x_est", x, "of shape (N, n) with n >= 6", got=f"shape {x.shape}")
    n_rows, n = x.shape
    Pa = check_array(P, "P", (n_rows, n, n))
    t = check_array(truth, "truth")
    if t.ndim != 2 or t.shape[0] != n_rows or t.shape[1] not in (6, n):
        raise ParameterError(
            "truth", t, f"of shape ({n_rows}, 6) or ({n_rows}, {n})", got=f"shape {t.shape}"
        )
    out = np.empty(n_rows)
    linalg.nees_rows(np.ascontiguousarray(x[:, : t.shape[1]] - t), Pa, out)
    if np.any(out < 0):
        raise ParameterError("P", Pa, "positive definite", got="a matrix that is not")
    return out
