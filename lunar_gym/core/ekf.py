"""The extended Kalman filter's kernels: time update, measurement update, iterated update.

The state is ``[x, y, z, vx, vy, vz]`` (n = 6) or, with an acceleration bias (LU/TU^2) that the
dynamics add, ``[..., bx, by, bz]`` (n = 9). The time update runs the state through RK4 substeps
of length h and the covariance through covariance substeps of ``covariance_stride`` state
substeps each (the last one shorter when the stride does not divide the substeps): a covariance
substep of length H runs :func:`lunar_gym.core.rk4.variational_step` over H from the state at its
start, whose exact transition Phi_k and sensitivity G_k (6 x 3) to an acceleration held over it
propagate the covariance of a model with white acceleration of power spectral density q =
``accel_psd`` per axis (LU^2/TU^3), realised as held over each covariance substep (variance
q / H), and a bias random walk of PSD w = ``bias_walk_psd`` (LU^2/TU^5, variance w H per
substep), so that the filter's noise does not depend on its substeps. With a stride of 1 the two
substeps coincide and the variational step advances the state too (its state is the RK4 step's to
the bit, so the state does not depend on the stride). The covariance needs far fewer substeps than
the state: the state's own error is what sets the substeps (an NRHO's perilune needs 200 per
interval), while the transition matrix over a few of them is still exact to well below the
covariance's own uncertainty (``benchmarks/navigation_speed.py --strides`` measures the
difference). With a ``tolerance`` (> 0) the substeps are instead the accepted steps of
the Dormand-Prince pair over the whole interval (:mod:`lunar_gym.core.dopri`, the truth's method,
its error control on the state), each step's Phi_k and G_k from
:func:`lunar_gym.core.dopri.variational_columns`, with the same noise per step::

    P <- Phi_k P Phi_k^T + (q / h) G_k G_k^T                                 (n = 6)
    F_k = [[Phi_k, G_k], [0, I3]],  P <- F_k P F_k^T + diag((q / h) G_k G_k^T, w h I3)

The measurement update (range and line of sight, :mod:`lunar_gym.core.measurement`) uses the
Joseph form and returns the normalised innovation squared (NIS, 3 degrees of freedom); the
iterated update relinearises at the iterate (Gauss-Newton on the measurement, the prior fixed).

Parameters travel as one record of :data:`PARAMS` (see :func:`parameters`).
"""

from __future__ import annotations

import enum
import math

import numba
import numpy as np

from lunar_gym.core import dopri
from lunar_gym.core.cr3bp import derivative
from lunar_gym.core.linalg import back_substitution, chol_norm2, cholesky, forward_substitution
from lunar_gym.core.measurement import (
    Z_NOT_FINITE,
    Z_OK,
    check_measurement,
    geometry,
    innovation,
)
from lunar_gym.core.rk4 import rk4_step, variational_step

__all__ = [
    "PARAMS",
    "Status",
    "MODE_PREDICT",
    "MODE_UPDATE",
    "MODE_STEP",
    "MODE_ITERATE",
    "SYMMETRY_RTOL",
    "ITERATED_MAX_ITER",
    "ITERATED_TOL",
    "parameters",
    "propagate_covariance",
    "predict_adaptive",
    "predict",
    "update",
    "iterated_update",
    "filter_step",
    "filter_rows",
    "filter_rows_parallel",
]

#: The filter's constants: mass parameter, process-noise power spectral densities (white
#: acceleration LU^2/TU^3 per axis; the bias's random walk LU^2/TU^5 per axis), measurement
#: variances (range LU^2, line of sight rad^2 per tangent axis), the observer's position (LU),
#: the prediction's error-control tolerance (0: fixed RK4 substeps; see the module docstring) and
#: the RK4 substeps per covariance substep.
PARAMS = np.dtype(
    [
        ("mu", np.float64),
        ("accel_psd", np.float64),
        ("bias_walk_psd", np.float64),
        ("range_var", np.float64),
        ("los_var", np.float64),
        ("observer", np.float64, (3,)),
        ("tolerance", np.float64),
        ("covariance_stride", np.int64),
    ]
)

#: What a filter call does: a time update, a measurement update, both, and an iterated update.
MODE_PREDICT, MODE_UPDATE, MODE_ITERATE = 1, 2, 4
#: A time update, then a measurement update.
MODE_STEP = MODE_PREDICT | MODE_UPDATE
#: ``|P_ij - P_ji|`` allowed, relative to sqrt(P_ii P_jj).
SYMMETRY_RTOL = 1e-8
#: The iterated update stops after this many relinearisations or a step below the tolerance.
ITERATED_MAX_ITER, ITERATED_TOL = 10, 1e-12


class Status(enum.IntEnum):
    """What a filter call reports (0 = fine)."""

    OK = 0
    BAD_X = 1  # the estimate is not finite
    BAD_P = 2  # the covariance is not finite or not symmetric
    NOT_PD = 3  # the covariance is not positive definite
    BAD_Z = 4  # the measurement is not finite
    BAD_Z_GEOMETRY = 5  # range not > 0 or line of sight not a unit vector
    AT_OBSERVER = 6  # the estimated position is at the observer
    S_NOT_PD = 7  # the innovation covariance is not positive definite
    NONFINITE_OUT = 8  # the result is not finite or not positive definite
    PREDICT_FAILED = 9  # the adaptive prediction's steps failed (a collision with a primary)


def parameters(mu, accel_psd, bias_walk_psd, range_sigma, los_sigma, observer,
               tolerance=0.0, covariance_stride=1) -> np.ndarray:  # fmt: skip
    """A one-element :data:`PARAMS` array from the process noise's PSDs (LU^2/TU^3, LU^2/TU^5), the
    measurement sigmas (LU, rad), the observer (LU), the prediction's tolerance (0: RK4) and the
    RK4 substeps per covariance substep (>= 1)."""
    if int(covariance_stride) < 1:
        raise ValueError(f"covariance_stride must be >= 1, got {covariance_stride!r}")
    p = np.zeros(1, dtype=PARAMS)
    p["covariance_stride"] = covariance_stride
    p["mu"] = mu
    p["accel_psd"] = accel_psd
    p["bias_walk_psd"] = bias_walk_psd
    p["range_var"] = range_sigma**2
    p["los_var"] = los_sigma**2
    p["observer"] = observer
    p["tolerance"] = tolerance
    return p


@numba.njit(cache=True, inline="always")
def propagate_covariance(P, n, phi, T, q, walk2):
    """P <- F P F^T + process noise for one substep, F from phi = [Phi_k | G_k] (see the module
    docstring); q and walk2 are the substep's variances (q / h and w h). Called with a literal n
    (6 or 9) so that the inlined loops have constant trip counts; T (6 x 9) is scratch."""
    for i in range(6):
        for j in range(n):
            s = 0.0
            for m in range(n):
                s += phi[i, m] * P[m, j]
            T[i, j] = s
    for i in range(6):
        for j in range(i, 6):
            s = 0.0
            for m in range(n):
                s += T[i, m] * phi[j, m]
            g = phi[i, 6] * phi[j, 6] + phi[i, 7] * phi[j, 7] + phi[i, 8] * phi[j, 8]
            v = s + q * g
            P[i, j] = v
            P[j, i] = v
    if n == 9:
        for i in range(6):
            for c in range(6, 9):
                P[i, c] = T[i, c]
                P[c, i] = T[i, c]
        for c in range(6, 9):
            P[c, c] += walk2


@numba.njit(cache=True, error_model="numpy")
def predict_adaptive(x, P, n, p, dt, phi, T):
    """Time update over dt (TU) by the Dormand-Prince pair to ``p.tolerance``, x (n) and P
    (n x n) in place, the covariance propagated over each accepted step (the module docstring).
    Returns False (x left partly updated) when the steps fail: a collision, detected as
    :func:`lunar_gym.core.dopri.propagate` does."""
    mu, tol = p.mu, p.tolerance
    ex = ey = ez = 0.0
    if n == 9:
        ex, ey, ez = x[6], x[7], x[8]
    y = np.empty(6)
    y_new = np.empty(6)
    k = np.empty((7, 6))
    u = np.empty((6, 6))
    for i in range(6):
        y[i] = x[i]
    d = derivative(y[0], y[1], y[2], y[3], y[4], y[5], mu, ex, ey, ez, None, 0.0)
    for i in range(6):
        k[0, i] = d[i]
    h = 0.125 * dt  # the first trial step (dopri.propagate's over one slot)
    t = 0.0
    steps = 0
    rejected = False
    while t < dt:
        if steps >= dopri.MAX_STEPS:
            return False
        steps += 1
        last = t + h >= dt
        hs = dt - t if last else h
        if t + hs == t:
            return False
        err = dopri.dopri_step(y, hs, t, mu, ex, ey, ez, None, tol, k, y_new)
        if err <= 1.0:
            dopri.variational_columns(y, hs, mu, k, u, phi)
            q = p.accel_psd / hs  # white noise of PSD accel_psd held over the step
            if n == 6:
                propagate_covariance(P, 6, phi, T, q, 0.0)
            else:
                propagate_covariance(P, 9, phi, T, q, p.bias_walk_psd * hs)
            t = dt if last else t + hs
            for i in range(6):
                y[i] = y_new[i]
                k[0, i] = k[6, i]
            h = dopri.next_length(h, hs, err, rejected, last)
            rejected = False
        elif math.isfinite(err):
            h = hs * max(dopri.SHRINK_MIN, dopri.SAFETY * err**-0.2)
            rejected = True
        else:
            return False
    for i in range(6):
        x[i] = y[i]
    return True


@numba.njit(cache=True, inline="always")
def predict(x, P, n, p, h, nsub, phi, T):
    """Time update over nsub substeps of length h (TU), x (n) and P (n x n) in place, the
    covariance over substeps of ``p.covariance_stride`` of them (see the module docstring); with
    ``p.tolerance`` > 0 :func:`predict_adaptive` over nsub h instead. Returns False when the
    prediction failed.

    The bias states (n = 9) are held over the substeps as the model's extra acceleration. ``phi``
    (6 x 9) and ``T`` (6 x 9) are scratch.
    """
    if p.tolerance > 0.0:
        return predict_adaptive(x, P, n, p, h * nsub, phi, T)
    mu = p.mu
    ex = ey = ez = 0.0
    if n == 9:
        ex, ey, ez = x[6], x[7], x[8]
    stride = p.covariance_stride
    y = x[:6].copy()  # the covariance substep's own start (its state output unused)
    done = 0
    while done < nsub:
        k = min(stride, nsub - done)
        hc = k * h
        q = p.accel_psd / hc  # white noise of PSD accel_psd held over the covariance substep
        walk2 = p.bias_walk_psd * hc
        if k == 1:  # the variational step advances the state (the same bits as rk4_step's)
            variational_step(x, h, mu, ex, ey, ez, phi)
        else:
            for i in range(6):
                y[i] = x[i]
            variational_step(y, hc, mu, ex, ey, ez, phi)
            x0, x1, x2, x3, x4, x5 = x[0], x[1], x[2], x[3], x[4], x[5]
            for _ in range(k):
                new, _stages = rk4_step(x0, x1, x2, x3, x4, x5, h, mu, ex, ey, ez, None, 0.0)
                x0, x1, x2, x3, x4, x5 = new
            x[0], x[1], x[2], x[3], x[4], x[5] = x0, x1, x2, x3, x4, x5
        if n == 6:
            propagate_covariance(P, 6, phi, T, q, walk2)
        else:
            propagate_covariance(P, 9, phi, T, q, walk2)
        done += k
    return True


@numba.njit(cache=True, inline="always")
def update(x, P, z, n, p, hp, y, HP, KT, B, C, S, L, w):
    """Joseph-form measurement update of x (n) and P (n x n) in place; returns (status, NIS).

    Scratch: hp (5 x 3), y (3), HP and KT (3 x n), B (n x n), C (n x 3), S and L (3 x 3), w (3).
    """
    rho = geometry(x, p.observer, hp)
    if rho == 0.0:
        return Status.AT_OBSERVER, 0.0
    r0, r1 = p.range_var, p.los_var
    # HP = H P (3 x n); H is zero past the position columns
    for a in range(3):
        for j in range(n):
            HP[a, j] = hp[a, 0] * P[0, j] + hp[a, 1] * P[1, j] + hp[a, 2] * P[2, j]
    # S = H P H^T + R, symmetrised
    for a in range(3):
        S[a, a] = HP[a, 0] * hp[a, 0] + HP[a, 1] * hp[a, 1] + HP[a, 2] * hp[a, 2]
        for b in range(a):
            S[a, b] = 0.5 * (
                HP[a, 0] * hp[b, 0] + HP[a, 1] * hp[b, 1] + HP[a, 2] * hp[b, 2]
                + HP[b, 0] * hp[a, 0] + HP[b, 1] * hp[a, 1] + HP[b, 2] * hp[a, 2]
            )  # fmt: skip
    S[0, 0] += r0
    S[1, 1] += r1
    S[2, 2] += r1
    if not cholesky(S, 3, L):
        return Status.S_NOT_PD, 0.0
    # K^T = S^-1 H P (3 x n), column by column
    for j in range(n):
        for a in range(3):
            w[a] = HP[a, j]
        forward_substitution(L, 3, w, w)
        back_substitution(L, 3, w, w)
        for a in range(3):
            KT[a, j] = w[a]
    innovation(z, rho, hp, y)
    y0, y1, y2 = y[0], y[1], y[2]
    nis = chol_norm2(L, 3, y, w)
    for i in range(n):
        x[i] += KT[0, i] * y0 + KT[1, i] * y1 + KT[2, i] * y2
    # Joseph form (I - K H) P (I - K H)^T + K R K^T, with H's zero columns skipped:
    # B = (I - K H) P = P - K (H P);  C = B H^T;  P+ = B - C K^T + K R K^T
    for i in range(n):
        for j in range(n):
            B[i, j] = P[i, j] - (KT[0, i] * HP[0, j] + KT[1, i] * HP[1, j] + KT[2, i] * HP[2, j])
    for i in range(n):
        for a in range(3):
            C[i, a] = B[i, 0] * hp[a, 0] + B[i, 1] * hp[a, 1] + B[i, 2] * hp[a, 2]
    for i in range(n):
        for j in range(n):
            P[i, j] = (
                B[i, j]
                - (C[i, 0] * KT[0, j] + C[i, 1] * KT[1, j] + C[i, 2] * KT[2, j])
                + (KT[0, i] * r0 * KT[0, j] + KT[1, i] * r1 * KT[1, j] + KT[2, i] * r1 * KT[2, j])
            )
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = v
            P[j, i] = v
    return Status.OK, nis


@numba.njit(cache=True, error_model="numpy")
def iterated_update(x, P, z, n, p, hp, y, HP, KT, B, C, S, L, w):
    """The iterated EKF update in place (the prior x, P fixed; relinearised at the iterate):
    x_{i+1} = x + K_i (y_i - H_i (x - x_i)), each K_i, y_i, H_i from :func:`update` at x_i, for at
    most :data:`ITERATED_MAX_ITER` relinearisations or until the step is below
    :data:`ITERATED_TOL`. Returns (status, NIS of the prior); P is the Joseph form at the last
    linearisation. Scratch as :func:`update`."""
    x0 = x.copy()
    p0 = P.copy()
    xi = x.copy()
    nis = 0.0
    for it in range(ITERATED_MAX_ITER):
        for a in range(n):
            x[a] = xi[a]
            for b in range(n):
                P[a, b] = p0[a, b]
        st, q = update(x, P, z, n, p, hp, y, HP, KT, B, C, S, L, w)
        if st != Status.OK:
            return st, 0.0
        if it == 0:
            nis = q
        s0 = s1 = s2 = 0.0  # H (x0 - x_i); H is zero past the position columns
        for k in range(3):
            d = x0[k] - xi[k]
            s0 += hp[0, k] * d
            s1 += hp[1, k] * d
            s2 += hp[2, k] * d
        step = 0.0
        for a in range(n):
            v = x[a] + (x0[a] - xi[a]) - (KT[0, a] * s0 + KT[1, a] * s1 + KT[2, a] * s2)
            step = max(step, abs(v - xi[a]))
            xi[a] = v
        if step <= ITERATED_TOL:
            break
    for a in range(n):
        x[a] = xi[a]
    return Status.OK, nis


@numba.njit(cache=True, error_model="numpy")
def filter_step(x, P, z, p, h, nsub, mode, xo, Po):
    """One filter call for one estimate: checks, then the time and/or measurement update.

    x (n), P (n x n) are read; the result goes to xo, Po. ``mode`` combines :data:`MODE_PREDICT`
    (nsub substeps of length h), :data:`MODE_UPDATE` (with the measurement z (4)) and
    :data:`MODE_ITERATE` (the update iterated). Returns (status, NIS).
    """
    n = x.shape[0]
    for i in range(n):
        if not math.isfinite(x[i]):
            return Status.BAD_X, 0.0
    for i in range(n):
        for j in range(i + 1):
            a, b = P[i, j], P[j, i]
            if not (math.isfinite(a) and math.isfinite(b)):
                return Status.BAD_P, 0.0
            if abs(a - b) > SYMMETRY_RTOL * math.sqrt(abs(P[i, i] * P[j, j])):
                return Status.BAD_P, 0.0
    if mode & MODE_UPDATE:
        zc = check_measurement(z)
        if zc != Z_OK:
            return (Status.BAD_Z if zc == Z_NOT_FINITE else Status.BAD_Z_GEOMETRY), 0.0
    work = np.empty((9, 9))
    if not cholesky(P, n, work):
        return Status.NOT_PD, 0.0
    for i in range(n):
        xo[i] = x[i]
        for j in range(n):
            Po[i, j] = P[i, j]
    nis = 0.0
    if mode & MODE_PREDICT:
        # (6, 9), the count computed from n (>= 1) so that the compiler cannot see it and
        # vectorises variational_step's column loop
        phi = np.empty((6, 6 + 3 * (n > 0)))
        T = np.empty((6, 9))
        if not predict(xo, Po, n, p, h, nsub, phi, T):
            return Status.PREDICT_FAILED, 0.0
    if mode & MODE_UPDATE:
        hp = np.empty((5, 3))
        y = np.empty(3)
        HP = np.empty((3, n))
        KT = np.empty((3, n))
        C = np.empty((n, 3))
        S = np.empty((3, 3))
        L = np.empty((3, 3))
        w = np.empty(3)
        if mode & MODE_ITERATE:
            st, nis = iterated_update(xo, Po, z, n, p, hp, y, HP, KT, work, C, S, L, w)
        else:
            st, nis = update(xo, Po, z, n, p, hp, y, HP, KT, work, C, S, L, w)
        if st != Status.OK:
            return st, 0.0
    for i in range(n):
        if not math.isfinite(xo[i]):
            return Status.NONFINITE_OUT, 0.0
    if not (math.isfinite(nis) and cholesky(Po, n, work)):
        return Status.NONFINITE_OUT, 0.0
    return Status.OK, nis


@numba.njit(cache=True, error_model="numpy")
def filter_rows(x, P, z, params, h, nsub, mode, xo, Po, nis, status):
    """:func:`filter_step` on every row (h (N,) substep lengths); returns the largest status."""
    worst = 0
    p = params[0]
    for i in range(x.shape[0]):
        status[i], nis[i] = filter_step(x[i], P[i], z[i], p, h[i], nsub, mode, xo[i], Po[i])
        worst = max(worst, status[i])
    return worst


@numba.njit(cache=True, parallel=True, error_model="numpy")
def filter_rows_parallel(x, P, z, params, h, nsub, mode, xo, Po, nis, status):
    """:func:`filter_rows` with the rows spread over threads (the same per-row function)."""
    for i in numba.prange(x.shape[0]):
        # (the record is taken inside the loop: numba cannot pass one into a parallel region)
        status[i], nis[i] = filter_step(x[i], P[i], z[i], params[0], h[i], nsub, mode, xo[i], Po[i])
    worst = 0
    for i in range(x.shape[0]):
        worst = max(worst, status[i])
    return worst
