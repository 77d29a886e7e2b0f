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
def _project_one_row(model, x, w, tol, max_iter, chi0, nuc, start, cn, piece, pt, dd, conv):
    """Project the state x (1, 6) from (chi0, its own nu); results in cn, pt, dd."""
    start[0, 0] = chi0
    start[0, 1] = _nu(x[0], nuc)
    _project_rows(model, x, w, start, tol, max_iter, 0, 1, cn, piece, pt, dd, conv)


@numba.njit(cache=True, error_model="numpy")
def _rows(
    r0, r1, rows, truth, est, cov, dv, dt, nsub, mu, acc, sun, noise, nav, prm, meas, model, w,
    tol, max_iter, nuc, chi, nu, echi, enu, point, epoint, dist, nis, nees, status, project_est,
):  # fmt: skip
    """Rows r0 <= r < r1 of ``rows``: impulse, truth, measurement and EKF, projections, NEES.

    A row whose truth cannot be propagated (it reached a primary) keeps its pre-step state and is
    marked diverged (status 4); so is a row whose filter step fails. The truth is projected in
    every case, so the distance reported is always that of the state reported.
    """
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
    xe = np.empty((1, 6))
    for r in range(r0, r1):
        i = rows[r]
        for k in range(3):
            truth[i, 3 + k] += dv[r, k]
        h = dt[i] / nsub
        if sun.shape[0] == 0:
            _rk4_core(truth[i], h, nsub, mu, acc[r], None, x_new)
        else:
            _rk4_core(truth[i], h, nsub, mu, acc[r], sun[r], x_new)
        ok = True
        for k in range(6):
            ok = ok and math.isfinite(x_new[k])
        if ok:
            for k in range(6):
                truth[i, k] = x_new[k]
            for k in range(3):
                est[i, 3 + k] += dv[r, k]
        else:  # reached a primary within the interval: undo the impulse, keep the state, end
            for k in range(3):
                truth[i, 3 + k] -= dv[r, k]
            status[i] = 4
        _project_one_row(model, truth[i : i + 1], w, tol, max_iter, chi[i], nuc, start, cn,
                         piece, pt, dd, conv)  # fmt: skip
        chi[i], nu[i] = cn[0, 0], cn[0, 1]
        dist[i, 0], dist[i, 1] = dd[0, 0], dd[0, 1]
        for k in range(6):
            point[i, k] = pt[0, k]
        if not ok:
            continue
        if nav:
            bad = _measure_batch(truth[i : i + 1], noise[r : r + 1], meas[:3], meas[3], meas[4], z)
            code, q = (
                (1, 0.0) if bad >= 0
                else _ekf_one(est[i], cov[i], z[0], prm, h, nsub, _MODE_STEP, xo, Po)
            )  # fmt: skip
            if code != 0:  # the filter failed (not the truth): the episode ends as diverged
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
        if project_est:
            for k in range(6):
                xe[0, k] = est[i, k]
            _project_one_row(model, xe, w, tol, max_iter, echi[i], nuc, start, cn, piece, pt, dd,
                             conv)  # fmt: skip
            echi[i], enu[i] = cn[0, 0], cn[0, 1]
            for k in range(6):
                epoint[i, k] = pt[0, k]
        else:
            echi[i], enu[i] = chi[i], nu[i]
            for k in range(6):
                epoint[i, k] = point[i, k]


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _rows_parallel(
    rows, truth, est, cov, dv, dt, nsub, mu, acc, sun, noise, nav, prm, meas, model, w, tol,
    max_iter, nuc, chi, nu, echi, enu, point, epoint, dist, nis, nees, status, project_est,
):  # fmt: skip
    m = rows.shape[0]
    for b in numba.prange((m + BLOCK - 1) // BLOCK):
        _rows(
            b * BLOCK, min(m, (b + 1) * BLOCK), rows, truth, est, cov, dv, dt, nsub, mu, acc, sun,
            noise, nav, prm, meas, model, w, tol, max_iter, nuc, chi, nu, echi, enu, point, epoint,
            dist, nis, nees, status, project_est,
        )  # fmt: skip


def step_rows(rows, *args) -> None:
    """Advance ``rows`` in place (see :class:`lunar_gym.envs.core.Simulator`)."""
    if rows.shape[0] <= BLOCK:
        _rows(0, rows.shape[0], rows, *args)
    else:
        _rows_parallel(rows, *args)


@numba.njit(cache=True)
def score_observe(truth, src, cov, chi, echi, enu, epoint, dist, last_dv, steps, max_steps, reason,
                  dt, prm, obs, reward, terminated, truncated):  # fmt: skip
    """Termination, reward and the float32 observation of every row (see the env manual).

    Termination looks at ``truth``; ``src`` is what the observation is built from (estimate or
    truth); ``prm`` holds, in order: the
    Moon's and the Earth's x and radii (LU), chi_lo, chi_hi, the tube radius and distance scale (LU),
    the dV weight and scale (VU), x_L, the four observation scales, 1.0 when the covariance is to
    be reported (0.0 with the truth or without navigation) and the nominal control interval (TU; the
    mean member period / impulses per revolution) that ``dt``, each row's interval, is relative to.
    """
    moon_x, moon_r, earth_x, earth_r = prm[0], prm[1], prm[2], prm[3]
    lo, hi, tube, dscale, w_dv, dvscale, xl = (
        prm[4],
        prm[5],
        prm[6],
        prm[7],
        prm[8],
        prm[9],
        prm[10],
    )
    s0, s1, s2, s3, with_cov, dt_ref = prm[11], prm[12], prm[13], prm[14], prm[15], prm[16]
    for i in range(src.shape[0]):
        d = dist[i]
        x, y, z = truth[i, 0], truth[i, 1], truth[i, 2]
        if reason[i] == 0:
            if d > tube:
                reason[i] = 1
            else:
                rm = math.sqrt((x - moon_x) ** 2 + y * y + z * z)
                re = math.sqrt((x - earth_x) ** 2 + y * y + z * z)
                if rm < moon_r or re < earth_r:
                    reason[i] = 2
                elif (chi[i] <= lo or chi[i] >= hi) and d > 0.05 * tube:
                    reason[i] = 3
        terminated[i] = reason[i] > 0
        truncated[i] = reason[i] == 0 and steps[i] >= max_steps[i]
        r = -((d / dscale) ** 2) - w_dv * last_dv[i] / dvscale
        if terminated[i]:
            r -= (tube / dscale) ** 2 * (max(max_steps[i] - steps[i], 0) + 1)
        reward[i] = r
        obs[i, 0] = (src[i, 0] - xl) / s0
        obs[i, 1] = src[i, 1] / s0
        obs[i, 2] = src[i, 2] / s0
        for k in range(3):
            obs[i, 3 + k] = src[i, 3 + k] / s1
            obs[i, 6 + k] = (src[i, k] - epoint[i, k]) / s2
            obs[i, 9 + k] = (src[i, 3 + k] - epoint[i, 3 + k]) / s3
        obs[i, 12] = 2.0 * (echi[i] - lo) / (hi - lo) - 1.0
        obs[i, 13] = math.cos(enu[i])
        obs[i, 14] = math.sin(enu[i])
        if with_cov > 0.0:
            obs[i, 15] = math.sqrt((cov[i, 0, 0] + cov[i, 1, 1] + cov[i, 2, 2]) / 3.0) / s2
            obs[i, 16] = math.sqrt((cov[i, 3, 3] + cov[i, 4, 4] + cov[i, 5, 5]) / 3.0) / s3
        else:
            obs[i, 15] = 0.0
            obs[i, 16] = 0.0
        obs[i, 17] = 2.0 * steps[i] / max_steps[i] - 1.0
        obs[i, 18] = dt[i] / dt_ref - 1.0
