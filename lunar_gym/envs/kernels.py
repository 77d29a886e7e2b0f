"""The environment's step as one numba kernel per batch: truth, filter, projections, NEES.

Each row runs the same per-row function whether the batch holds 1 or 64 rows (rows are spread over
threads in blocks for large batches), so results do not depend on the batch. The pieces are the
project's own kernels: :func:`lunar_gym.dynamics._rk4_core` (truth), the EKF and measurement kernels
of :mod:`lunar_gym.navigation`, and the family model's projection (:mod:`lunar_gym.family_model`).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from lunar_gym.dynamics import _rk4_core
from lunar_gym.family_model import _project_rows
from lunar_gym.navigation import _MODE_STEP, _ekf_one, _measure_batch

__all__ = ["step_rows", "nu_coefficients"]

#: Rows per block of the parallel kernel; smaller batches run serially.
BLOCK = 4


def nu_coefficients(kind: str, libration_x: float, moon_x: float, branch) -> np.ndarray:
    """(c_y, c_x, c_z, x_L) with nu = atan2(c_y y, c_x (x - x_L) + c_z z): the model's nu_angle."""
    if kind == "lyapunov":
        sgn = 1.0 if libration_x < moon_x else -1.0
        return np.array([sgn, sgn, 0.0, libration_x])
    return np.array([1.0, 0.0, 1.0 if branch == "northern" else -1.0, libration_x])


@numba.njit(cache=True, inline="always")
def _nu(x, c):
    return math.atan2(c[0] * x[1], c[1] * (x[0] - c[3]) + c[2] * x[2])


@numba.njit(cache=True)
def _nees6(e, P, work):
    """e^T P^-1 e for the leading 6 x 6 block (Cholesky); -1 if not positive definite."""
    for i in range(6):
        for j in range(i + 1):
            s = P[i, j]
            for k in range(j):
                s -= work[i, k] * work[j, k]
            if i == j:
                if not s > 0.0:
                    return -1.0
                work[i, i] = math.sqrt(s)
            else:
                work[i, j] = s / work[j, j]
    total = 0.0
    y = np.empty(6)
    for i in range(6):
        s = e[i]
        for k in range(i):
            s -= work[i, k] * y[k]
        y[i] = s / work[i, i]
        total += y[i] * y[i]
    return total


@numba.njit(cache=True, error_model="numpy")
def _rows(
    r0, r1, rows, truth, est, cov, dv, dt, nsub, mu, acc, sun, noise, nav, prm, nsub_f, meas,
    model, w, tol, max_iter, nuc, chi, nu, echi, enu, point, epoint, dist, nis, nees, status,
    project_est,
):  # fmt: skip
    n = est.shape[1]
    x_new = np.empty(6)
    xo = np.empty(n)
    Po = np.empty((n, n))
    z = np.empty((1, 4))
    start = np.empty((1, 2))
    cn = np.empty((1, 2))
    piece = np.empty(1, dtype=np.int64)
    pt = np.empty((1, 6))
    dd = np.empty((1, 2))
    conv = np.empty(1, dtype=np.bool_)
    work = np.empty((6, 6))
    e = np.empty(6)
    for r in range(r0, r1):
        i = rows[r]
        for k in range(3):
            truth[i, 3 + k] += dv[r, k]
            est[i, 3 + k] += dv[r, k]
        h = dt[i] / nsub
        if sun.shape[0] == 0:
            _rk4_core(truth[i], h, nsub, mu, acc[r], None, x_new)
        else:
            _rk4_core(truth[i], h, nsub, mu, acc[r], sun[r], x_new)
        ok = True
        for k in range(6):
            ok = ok and math.isfinite(x_new[k])
        if not ok:
            status[i] = 4  # hit a primary: the row keeps its state and ends
            continue
        for k in range(6):
            truth[i, k] = x_new[k]
        if nav:
            if (
                _measure_batch(truth[i : i + 1], noise[r : r + 1], meas[:3], meas[3], meas[4], z)
                >= 0
            ):
                status[i] = 4
                continue
            code, q = _ekf_one(
                est[i], cov[i], z[0], prm, dt[i] / nsub_f, nsub_f, _MODE_STEP, xo, Po
            )
            if code != 0:
                status[i] = 4
                continue
            nis[i] = q
            for a in range(n):
                est[i, a] = xo[a]
                for b in range(n):
                    cov[i, a, b] = Po[a, b]
            for k in range(6):
                e[k] = est[i, k] - truth[i, k]
            nees[i] = _nees6(e, cov[i], work)
        else:
            for k in range(6):
                est[i, k] = truth[i, k]
        start[0, 0] = chi[i]
        start[0, 1] = _nu(truth[i], nuc)
        _project_rows(
            model, truth[i : i + 1], w, start, tol, max_iter, 0, 1, cn, piece, pt, dd, conv
        )
        chi[i], nu[i] = cn[0, 0], cn[0, 1]
        dist[i, 0], dist[i, 1] = dd[0, 0], dd[0, 1]
        for k in range(6):
            point[i, k] = pt[0, k]
        if project_est:
            xe = est[i, :6].copy().reshape(1, 6)
            start[0, 0] = echi[i]
            start[0, 1] = _nu(xe[0], nuc)
            _project_rows(model, xe, w, start, tol, max_iter, 0, 1, cn, piece, pt, dd, conv)
            echi[i], enu[i] = cn[0, 0], cn[0, 1]
            for k in range(6):
                epoint[i, k] = pt[0, k]
        else:
            echi[i], enu[i] = chi[i], nu[i]
            for k in range(6):
                epoint[i, k] = point[i, k]


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _rows_parallel(
    rows, truth, est, cov, dv, dt, nsub, mu, acc, sun, noise, nav, prm, nsub_f, meas, model, w,
    tol, max_iter, nuc, chi, nu, echi, enu, point, epoint, dist, nis, nees, status, project_est,
):  # fmt: skip
    m = rows.shape[0]
    for b in numba.prange((m + BLOCK - 1) // BLOCK):
        _rows(
            b * BLOCK, min(m, (b + 1) * BLOCK), rows, truth, est, cov, dv, dt, nsub, mu, acc, sun,
            noise, nav, prm, nsub_f, meas, model, w, tol, max_iter, nuc, chi, nu, echi, enu, point,
            epoint, dist, nis, nees, status, project_est,
        )  # fmt: skip


def step_rows(rows, *args) -> None:
    """Advance ``rows`` in place (see :class:`lunar_gym.envs.core.Simulator`)."""
    if rows.shape[0] <= BLOCK:
        _rows(0, rows.shape[0], rows, *args)
    else:
        _rows_parallel(rows, *args)
