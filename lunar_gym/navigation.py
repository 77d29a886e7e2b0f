"""Measurement models (range and line of sight) and the extended Kalman filter, for batches of envs.

All quantities are nondimensional (LU, TU, VU, LU/TU^2; rotating frame), except the arguments people
set, which carry their unit in their name (``range_sigma_km``, ``los_sigma_arcsec``). Everything works
on batches: a leading dimension N (N = 1 for a single env). The numeric work runs in numba kernels whose
per-element code is the same function for every batch size, so element i of a batch is bit for bit the
result of a batch of one with the same inputs.

Measurements
------------
One set per control interval from an observer fixed in the rotating frame (the Moon's centre by
default): the range rho = |r - r_o| and the line-of-sight unit vector u = (r - r_o) / rho, stored as
``z = [rho, ux, uy, uz]`` (LU, unit vector). The LOS residual is expressed in a tangent-plane basis
(e1, e2) orthonormal to the *predicted* u, which has no singularity anywhere on the sphere (unlike
azimuth and elevation at the poles)::

    residual = [rho_meas - rho_pred, e1 . u_meas, e2 . u_meas]       (small-angle, radians)
    H        = [[u^T, 0], [e1^T (I - u u^T) / rho, 0], [e2^T (I - u u^T) / rho, 0]]
    R        = diag(sigma_rho^2, sigma_theta^2, sigma_theta^2)

The basis is built deterministically by :func:`tangent_basis`: e1 is the z axis projected on the
tangent plane and normalised (the x axis instead within 25.8 degrees of the poles, |u_z| >= 0.9), and
e2 = u x e1, so (e1, e2, u) is right-handed.

Filter
------
:class:`EKF` estimates ``[x, y, z, vx, vy, vz]`` or, with ``estimate_bias=True``, also a constant
acceleration bias ``[bx, by, bz]`` (LU/TU^2) that the dynamics add. The time update runs the shared
fixed-step RK4 (the equations of :mod:`lunar_gym.dynamics`) one substep at a time; each substep gives
its exact discrete transition Phi_k and the sensitivity G_k (6 x 3) to an acceleration held over it, and
the covariance follows the discrete model with white acceleration of standard deviation
``accel_sigma`` per axis, held constant over each substep::

    P <- Phi_k P Phi_k^T + sigma_a^2 G_k G_k^T                          (6 states)
    F_k = [[Phi_k, G_k], [0, I3]],  P <- F_k P F_k^T + diag(sigma_a^2 G_k G_k^T, sigma_w^2 I3)

(9 states, sigma_w = ``bias_walk_sigma`` per substep). The measurement update uses the Joseph form and
returns the normalised innovation squared (NIS, 3 degrees of freedom).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import numba
import numpy as np

from lunar_gym.dynamics import _acc, _hess
from lunar_gym.system import CR3BPSystem

__all__ = ["MeasurementModel", "EKF", "tangent_basis", "nees", "OBSERVERS"]

log = logging.getLogger(__name__)

#: Named observer sites; any 3-vector (LU, rotating frame) is accepted too.
OBSERVERS = ("moon", "earth")

_ARCSEC = math.pi / 648_000.0
# tolerances of the boundary checks on caller-supplied arrays
_SYM_RTOL = 1e-8  # |P_ij - P_ji| <= _SYM_RTOL sqrt(P_ii P_jj)
_UNIT_TOL = 1e-9  # | |u_meas| - 1 |
# the tangent basis is built from the z axis, or from the x axis where |u_z| >= _POLE_UZ
_POLE_UZ = 0.9

# status codes written by the kernels (0 = fine); messages in _STATUS
_BAD_X, _BAD_P, _NOT_PD, _BAD_Z, _BAD_Z_GEOM, _AT_OBSERVER, _S_NOT_PD, _NONFINITE_OUT = range(1, 9)
_STATUS = {
    _BAD_X: (ValueError, "x must be finite"),
    _BAD_P: (ValueError, f"P must be finite and symmetric (to {_SYM_RTOL:g} relative)"),
    _NOT_PD: (ValueError, "P must be positive definite"),
    _BAD_Z: (ValueError, "z must be finite"),
    _BAD_Z_GEOM: (
        ValueError,
        f"z must be [range > 0 (LU), unit LOS vector (norm 1 within {_UNIT_TOL:g})]",
    ),
    _AT_OBSERVER: (ValueError, "the position coincides with the observer (range 0)"),
    _S_NOT_PD: (FloatingPointError, "innovation covariance S is not positive definite"),
    _NONFINITE_OUT: (
        FloatingPointError,
        "the filter produced a non-finite or non-positive-definite result (divergence, or a "
        "trajectory through a primary?)",
    ),
}

_MODE_PREDICT, _MODE_UPDATE, _MODE_STEP, _MODE_ITERATE = 1, 2, 3, 4
_IEKF_ITER, _IEKF_TOL = 10, 1e-12  # iterated update: at most 10 relinearisations

# packed parameters of the EKF kernel
_I_MU, _I_H, _I_Q, _I_WALK2, _I_R0, _I_R1, _I_OX = 0, 1, 2, 3, 4, 5, 6
_N_PRM = 9


# ------------------------------------------------------------------------------- scalar kernels
@numba.njit(cache=True, inline="always")
def _basis(u0, u1, u2):
    """Tangent basis (e1, e2) at the unit vector u: e1 from the z axis, or the x axis near the poles.

    e1 = unit(a - (a . u) u) with a = z unless |u_z| >= _POLE_UZ, then a = x; e2 = u x e1. Each branch is
    smooth (|a - (a . u) u| >= 0.43), so the basis is smooth everywhere except across the cone
    |u_z| = _POLE_UZ, where it turns by a fixed rotation -- harmless, since residual and H always use
    the same basis.
    """
    if abs(u2) < _POLE_UZ:
        e0, e1, e2 = -u2 * u0, -u2 * u1, 1.0 - u2 * u2
    else:
        e0, e1, e2 = 1.0 - u0 * u0, -u0 * u1, -u0 * u2
    inv = 1.0 / math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    e0 *= inv
    e1 *= inv
    e2 *= inv
    f0 = u1 * e2 - u2 * e1
    f1 = u2 * e0 - u0 * e2
    f2 = u0 * e1 - u1 * e0
    return e0, e1, e2, f0, f1, f2


@numba.njit(cache=True, inline="always")
def _geometry(x, o, hp):
    """Predicted range; into hp (5 x 3) H's position block (rows 0-2) and e1, e2 (rows 3-4).

    Returns rho, or 0.0 when x is at the observer (hp then untouched).
    """
    d0, d1, d2 = x[0] - o[0], x[1] - o[1], x[2] - o[2]
    rho = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    if not rho > 0.0:
        return 0.0
    u0, u1, u2 = d0 / rho, d1 / rho, d2 / rho
    e0, e1, e2, f0, f1, f2 = _basis(u0, u1, u2)
    hp[0, 0], hp[0, 1], hp[0, 2] = u0, u1, u2
    # e^T (I - u u^T) / rho, the projection written out (e is orthogonal to u to rounding)
    pe = e0 * u0 + e1 * u1 + e2 * u2
    pf = f0 * u0 + f1 * u1 + f2 * u2
    hp[1, 0], hp[1, 1], hp[1, 2] = (e0 - pe * u0) / rho, (e1 - pe * u1) / rho, (e2 - pe * u2) / rho
    hp[2, 0], hp[2, 1], hp[2, 2] = (f0 - pf * u0) / rho, (f1 - pf * u1) / rho, (f2 - pf * u2) / rho
    hp[3, 0], hp[3, 1], hp[3, 2] = e0, e1, e2
    hp[4, 0], hp[4, 1], hp[4, 2] = f0, f1, f2
    return rho


@numba.njit(cache=True, inline="always")
def _innovation(z, rho, hp, y):
    """Residual [rho_meas - rho, e1 . u_meas, e2 . u_meas] into y, with rho, hp from _geometry."""
    y[0] = z[0] - rho
    y[1] = hp[3, 0] * z[1] + hp[3, 1] * z[2] + hp[3, 2] * z[3]
    y[2] = hp[4, 0] * z[1] + hp[4, 1] * z[2] + hp[4, 2] * z[3]


@numba.njit(cache=True, inline="always")
def _check_z(z):
    for k in range(4):
        if not math.isfinite(z[k]):
            return _BAD_Z
    nu = math.sqrt(z[1] * z[1] + z[2] * z[2] + z[3] * z[3])
    if not (z[0] > 0.0 and abs(nu - 1.0) <= _UNIT_TOL):
        return _BAD_Z_GEOM
    return 0


@numba.njit(cache=True, inline="always")
def _cholesky_ok(a, n, work):
    """True when the symmetric n x n matrix a (lower triangle read) is positive definite."""
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= work[j, k] * work[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        work[j, j] = d
        for i in range(j + 1, n):
            t = a[i, j]
            for k in range(j):
                t -= work[i, k] * work[j, k]
            work[i, j] = t / d
    return True


# Initial sensitivities of one substep: rows 0-5 are [I6 | 0] (the STM columns, then the three
# acceleration columns), rows 6-8 the unit acceleration forcing the velocity rows of columns 6-8.
_SENS_INIT = np.zeros((9, 9))
_SENS_INIT[:6, :6] = np.eye(6)
_SENS_INIT[6:, 6:] = np.eye(3)


@numba.njit(cache=True, inline="always")
def _substep_stm(x, h, mu, ex, ey, ez, phi):
    """One RK4 substep of x (6, in place) with [Phi_k | G_k] (6 x 9) into phi.

    G_k is the sensitivity to the acceleration (ex, ey, ez) held over the substep. The arithmetic is
    that of ``dynamics._rk4_stm_core(x, h, 1, mu, [[ex, ey, ez]], x_out, phi_out_6x9)`` -- the same
    equations (``cr3bp_acceleration``, ``cr3bp_potential_hessian``), the same operations in the same
    order, and a test holds the two bitwise equal -- rearranged for speed: the four stage states and
    Hessians first, then each of the nine sensitivity columns through its four stages in registers,
    with no allocation (the allocations of ``_rk4_stm_core`` cost more than its arithmetic at one
    substep per call: 28 us against 6 us for 50 substeps).
    """
    hh = 0.5 * h
    h6 = h / 6.0
    x0, x1, x2, x3, x4, x5 = x[0], x[1], x[2], x[3], x[4], x[5]
    ax, ay, az = _acc(x0, x1, x2, x3, x4, x5, mu)
    a0, a1, a2, a3, a4, a5 = x3, x4, x5, ax + ex, ay + ey, az + ez
    axx, ayy, azz, axy, axz, ayz = _hess(x0, x1, x2, mu)
    t0, t1, t2 = x0 + hh * a0, x1 + hh * a1, x2 + hh * a2
    t3, t4, t5 = x3 + hh * a3, x4 + hh * a4, x5 + hh * a5
    ax, ay, az = _acc(t0, t1, t2, t3, t4, t5, mu)
    b0, b1, b2, b3, b4, b5 = t3, t4, t5, ax + ex, ay + ey, az + ez
    bxx, byy, bzz, bxy, bxz, byz = _hess(t0, t1, t2, mu)
    t0, t1, t2 = x0 + hh * b0, x1 + hh * b1, x2 + hh * b2
    t3, t4, t5 = x3 + hh * b3, x4 + hh * b4, x5 + hh * b5
    ax, ay, az = _acc(t0, t1, t2, t3, t4, t5, mu)
    c0, c1, c2, c3, c4, c5 = t3, t4, t5, ax + ex, ay + ey, az + ez
    cxx, cyy, czz, cxy, cxz, cyz = _hess(t0, t1, t2, mu)
    t0, t1, t2 = x0 + h * c0, x1 + h * c1, x2 + h * c2
    t3, t4, t5 = x3 + h * c3, x4 + h * c4, x5 + h * c5
    ax, ay, az = _acc(t0, t1, t2, t3, t4, t5, mu)
    d0, d1, d2, d3, d4, d5 = t3, t4, t5, ax + ex, ay + ey, az + ez
    dxx, dyy, dzz, dxy, dxz, dyz = _hess(t0, t1, t2, mu)
    x[0] = x0 + h6 * (a0 + 2.0 * (b0 + c0) + d0)
    x[1] = x1 + h6 * (a1 + 2.0 * (b1 + c1) + d1)
    x[2] = x2 + h6 * (a2 + 2.0 * (b2 + c2) + d2)
    x[3] = x3 + h6 * (a3 + 2.0 * (b3 + c3) + d3)
    x[4] = x4 + h6 * (a4 + 2.0 * (b4 + c4) + d4)
    x[5] = x5 + h6 * (a5 + 2.0 * (b5 + c5) + d5)
    # each column p: k = A p + f, A = [[0, I], [U, 2 Omega]] at the stage, f the unit forcing. The
    # columns are independent, so LLVM runs four at a time in SIMD registers -- but only with a
    # trip count it does not know at compile time (it leaves known counts below 16 scalar).
    for j in range(phi.shape[1]):
        p0, p1, p2 = _SENS_INIT[0, j], _SENS_INIT[1, j], _SENS_INIT[2, j]
        p3, p4, p5 = _SENS_INIT[3, j], _SENS_INIT[4, j], _SENS_INIT[5, j]
        f3, f4, f5 = _SENS_INIT[6, j], _SENS_INIT[7, j], _SENS_INIT[8, j]
        k10, k11, k12 = p3, p4, p5
        k13 = axx * p0 + axy * p1 + axz * p2 + 2.0 * p4 + f3
        k14 = axy * p0 + ayy * p1 + ayz * p2 - 2.0 * p3 + f4
        k15 = axz * p0 + ayz * p1 + azz * p2 + f5
        q0, q1, q2 = p0 + hh * k10, p1 + hh * k11, p2 + hh * k12
        q3, q4, q5 = p3 + hh * k13, p4 + hh * k14, p5 + hh * k15
        k20, k21, k22 = q3, q4, q5
        k23 = bxx * q0 + bxy * q1 + bxz * q2 + 2.0 * q4 + f3
        k24 = bxy * q0 + byy * q1 + byz * q2 - 2.0 * q3 + f4
        k25 = bxz * q0 + byz * q1 + bzz * q2 + f5
        q0, q1, q2 = p0 + hh * k20, p1 + hh * k21, p2 + hh * k22
        q3, q4, q5 = p3 + hh * k23, p4 + hh * k24, p5 + hh * k25
        k30, k31, k32 = q3, q4, q5
        k33 = cxx * q0 + cxy * q1 + cxz * q2 + 2.0 * q4 + f3
        k34 = cxy * q0 + cyy * q1 + cyz * q2 - 2.0 * q3 + f4
        k35 = cxz * q0 + cyz * q1 + czz * q2 + f5
        q0, q1, q2 = p0 + h * k30, p1 + h * k31, p2 + h * k32
        q3, q4, q5 = p3 + h * k33, p4 + h * k34, p5 + h * k35
        k40, k41, k42 = q3, q4, q5
        k43 = dxx * q0 + dxy * q1 + dxz * q2 + 2.0 * q4 + f3
        k44 = dxy * q0 + dyy * q1 + dyz * q2 - 2.0 * q3 + f4
        k45 = dxz * q0 + dyz * q1 + dzz * q2 + f5
        phi[0, j] = p0 + h6 * (k10 + 2.0 * (k20 + k30) + k40)
        phi[1, j] = p1 + h6 * (k11 + 2.0 * (k21 + k31) + k41)
        phi[2, j] = p2 + h6 * (k12 + 2.0 * (k22 + k32) + k42)
        phi[3, j] = p3 + h6 * (k13 + 2.0 * (k23 + k33) + k43)
        phi[4, j] = p4 + h6 * (k14 + 2.0 * (k24 + k34) + k44)
        phi[5, j] = p5 + h6 * (k15 + 2.0 * (k25 + k35) + k45)


# ---------------------------------------------------------------------------------- EKF kernel
@numba.njit(cache=True, inline="always")
def _propagate_cov(P, n, phi, T, q, walk2):
    """P <- F P F^T + process noise for one substep, F = phi[:, :n] (bias block: see module doc).

    Called with a literal n (6 or 9) so that the inlined loops have constant trip counts.
    """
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


@numba.njit(cache=True, inline="always")
def _predict(x, P, n, prm, h, nsub, phi, T):
    """Time update over nsub substeps of length h, x (n) and P (n x n) in place."""
    mu, q, walk2 = prm[_I_MU], prm[_I_Q], prm[_I_WALK2]
    ex = ey = ez = 0.0
    if n == 9:
        ex, ey, ez = x[6], x[7], x[8]
    for _ in range(nsub):
        _substep_stm(x, h, mu, ex, ey, ez, phi)
        if n == 6:
            _propagate_cov(P, 6, phi, T, q, walk2)
        else:
            _propagate_cov(P, 9, phi, T, q, walk2)


@numba.njit(cache=True, inline="always")
def _update(x, P, z, n, prm, hp, y, HP, KT, B, C):
    """Joseph-form measurement update of x (n) and P (n x n) in place; returns (status, NIS)."""
    o = prm[_I_OX : _I_OX + 3]
    rho = _geometry(x, o, hp)
    if rho == 0.0:
        return _AT_OBSERVER, 0.0
    r0, r1 = prm[_I_R0], prm[_I_R1]
    # HP = H P (3 x n); H is zero past the position columns
    for a in range(3):
        for j in range(n):
            HP[a, j] = hp[a, 0] * P[0, j] + hp[a, 1] * P[1, j] + hp[a, 2] * P[2, j]
    # S = H P H^T + R and its Cholesky factor L (lower), written out for 3 x 3
    s00 = HP[0, 0] * hp[0, 0] + HP[0, 1] * hp[0, 1] + HP[0, 2] * hp[0, 2] + r0
    s11 = HP[1, 0] * hp[1, 0] + HP[1, 1] * hp[1, 1] + HP[1, 2] * hp[1, 2] + r1
    s22 = HP[2, 0] * hp[2, 0] + HP[2, 1] * hp[2, 1] + HP[2, 2] * hp[2, 2] + r1
    s10 = 0.5 * (
        HP[1, 0] * hp[0, 0] + HP[1, 1] * hp[0, 1] + HP[1, 2] * hp[0, 2]
        + HP[0, 0] * hp[1, 0] + HP[0, 1] * hp[1, 1] + HP[0, 2] * hp[1, 2]
    )  # fmt: skip
    s20 = 0.5 * (
        HP[2, 0] * hp[0, 0] + HP[2, 1] * hp[0, 1] + HP[2, 2] * hp[0, 2]
        + HP[0, 0] * hp[2, 0] + HP[0, 1] * hp[2, 1] + HP[0, 2] * hp[2, 2]
    )  # fmt: skip
    s21 = 0.5 * (
        HP[2, 0] * hp[1, 0] + HP[2, 1] * hp[1, 1] + HP[2, 2] * hp[1, 2]
        + HP[1, 0] * hp[2, 0] + HP[1, 1] * hp[2, 1] + HP[1, 2] * hp[2, 2]
    )  # fmt: skip
    if not s00 > 0.0:
        return _S_NOT_PD, 0.0
    l00 = math.sqrt(s00)
    l10 = s10 / l00
    l20 = s20 / l00
    d11 = s11 - l10 * l10
    if not d11 > 0.0:
        return _S_NOT_PD, 0.0
    l11 = math.sqrt(d11)
    l21 = (s21 - l20 * l10) / l11
    d22 = s22 - l20 * l20 - l21 * l21
    if not d22 > 0.0:
        return _S_NOT_PD, 0.0
    l22 = math.sqrt(d22)
    # K^T = S^-1 H P (3 x n): forward then back substitution, column by column
    for j in range(n):
        w0 = HP[0, j] / l00
        w1 = (HP[1, j] - l10 * w0) / l11
        w2 = (HP[2, j] - l20 * w0 - l21 * w1) / l22
        k2 = w2 / l22
        k1 = (w1 - l21 * k2) / l11
        KT[0, j] = (w0 - l10 * k1 - l20 * k2) / l00
        KT[1, j] = k1
        KT[2, j] = k2
    _innovation(z, rho, hp, y)
    y0, y1, y2 = y[0], y[1], y[2]
    w0 = y0 / l00
    w1 = (y1 - l10 * w0) / l11
    w2 = (y2 - l20 * w0 - l21 * w1) / l22
    nis = w0 * w0 + w1 * w1 + w2 * w2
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
    return 0, nis


@numba.njit(cache=True, error_model="numpy")
def _iterated_update(x, P, z, n, prm, hp, y, HP, KT, B, C):
    """The iterated EKF update in place (the prior x, P fixed; relinearised at the iterate):
    x_{i+1} = x + K_i (y_i - H_i (x - x_i)), each K_i, y_i, H_i from :func:`_update` at x_i.
    Returns (status, NIS of the prior); P is the Joseph form at the last linearisation."""
    x0 = x.copy()
    p0 = P.copy()
    xi = x.copy()
    nis = 0.0
    for it in range(_IEKF_ITER):
        for a in range(n):
            x[a] = xi[a]
            for b in range(n):
                P[a, b] = p0[a, b]
        st, q = _update(x, P, z, n, prm, hp, y, HP, KT, B, C)
        if st:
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
        if step <= _IEKF_TOL:
            break
    for a in range(n):
        x[a] = xi[a]
    return 0, nis


@numba.njit(cache=True, error_model="numpy")
def _ekf_one(x, P, z, prm, h, nsub, mode, xo, Po):
    """One filter call for one element (substeps of length h): checks, predict and/or update.

    Returns (status, NIS).
    """
    n = x.shape[0]
    for i in range(n):
        if not math.isfinite(x[i]):
            return _BAD_X, 0.0
    for i in range(n):
        for j in range(i + 1):
            a, b = P[i, j], P[j, i]
            if not (math.isfinite(a) and math.isfinite(b)):
                return _BAD_P, 0.0
            if abs(a - b) > _SYM_RTOL * math.sqrt(abs(P[i, i] * P[j, j])):
                return _BAD_P, 0.0
    if mode & _MODE_UPDATE:
        st = _check_z(z)
        if st:
            return st, 0.0
    work = np.empty((9, 9))
    if not _cholesky_ok(P, n, work):
        return _NOT_PD, 0.0
    for i in range(n):
        xo[i] = x[i]
        for j in range(n):
            Po[i, j] = P[i, j]
    nis = 0.0
    if mode & _MODE_PREDICT:
        # (6, 9), the count computed from n (>= 1) so that the compiler cannot see it and
        # vectorises _substep_stm's column loop
        phi = np.empty((6, 6 + 3 * (n > 0)))
        T = np.empty((6, 9))
        _predict(xo, Po, n, prm, h, nsub, phi, T)
    if mode & _MODE_UPDATE:
        hp = np.empty((5, 3))
        y = np.empty(3)
        HP = np.empty((3, n))
        KT = np.empty((3, n))
        C = np.empty((n, 3))
        if mode & _MODE_ITERATE:
            st, nis = _iterated_update(xo, Po, z, n, prm, hp, y, HP, KT, work, C)
        else:
            st, nis = _update(xo, Po, z, n, prm, hp, y, HP, KT, work, C)
        if st:
            return st, 0.0
    for i in range(n):
        if not math.isfinite(xo[i]):
            return _NONFINITE_OUT, 0.0
    if not (math.isfinite(nis) and _cholesky_ok(Po, n, work)):
        return _NONFINITE_OUT, 0.0
    return 0, nis


@numba.njit(cache=True, error_model="numpy")
def _ekf_serial(x, P, z, prm, hs, nsub, mode, xo, Po, nis, status):
    """_ekf_one on every row; hs (N,) substep lengths per row, or (0,) for prm's."""
    code = 0
    for i in range(x.shape[0]):
        h = hs[i] if hs.shape[0] > 0 else prm[_I_H]
        status[i], nis[i] = _ekf_one(x[i], P[i], z[i], prm, h, nsub, mode, xo[i], Po[i])
        code = max(code, status[i])
    return code


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _ekf_parallel(x, P, z, prm, hs, nsub, mode, xo, Po, nis, status):
    """:func:`_ekf_serial` with the rows spread over threads (the same per-row function)."""
    for i in numba.prange(x.shape[0]):
        h = hs[i] if hs.shape[0] > 0 else prm[_I_H]
        status[i], nis[i] = _ekf_one(x[i], P[i], z[i], prm, h, nsub, mode, xo[i], Po[i])
    code = 0
    for i in range(x.shape[0]):
        code = max(code, status[i])
    return code


# ------------------------------------------------------------------------ measurement kernels
@numba.njit(cache=True, error_model="numpy")
def _measure_batch(truth, noise, o, sr, st, out):
    """Simulated z = [rho + sr n0, unit(u + st (n1 f1 + n2 f2))]; returns the first bad row or -1."""
    for i in range(truth.shape[0]):
        d0, d1, d2 = truth[i, 0] - o[0], truth[i, 1] - o[1], truth[i, 2] - o[2]
        rho = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if not rho > 0.0:
            return i
        u0, u1, u2 = d0 / rho, d1 / rho, d2 / rho
        e0, e1, e2, f0, f1, f2 = _basis(u0, u1, u2)
        a, b = st * noise[i, 1], st * noise[i, 2]
        v0 = u0 + a * e0 + b * f0
        v1 = u1 + a * e1 + b * f1
        v2 = u2 + a * e2 + b * f2
        nv = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        out[i, 0] = rho + sr * noise[i, 0]
        out[i, 1] = v0 / nv
        out[i, 2] = v1 / nv
        out[i, 3] = v2 / nv
    return -1


@numba.njit(cache=True, error_model="numpy")
def _residual_jacobian_batch(states, z, o, res, jac):
    """Residuals (m, 3) (when z has rows) and H (m, 3, 6); returns the first bad row or -1."""
    hp = np.empty((5, 3))
    y = np.empty(3)
    for i in range(states.shape[0]):
        rho = _geometry(states[i], o, hp)
        if rho == 0.0:
            return i
        for a in range(3):
            for c in range(3):
                jac[i, a, c] = hp[a, c]
                jac[i, a, c + 3] = 0.0
        if z.shape[0] > 0:
            _innovation(z[i], rho, hp, y)
            res[i, 0], res[i, 1], res[i, 2] = y[0], y[1], y[2]
    return -1


@numba.njit(cache=True)
def _check_z_batch(z):
    for i in range(z.shape[0]):
        if _check_z(z[i]):
            return i
    return -1


# ---------------------------------------------------------------------------- validation helpers
def _positive(value, name: str, allow_zero: bool = False) -> float:
    what = ">= 0" if allow_zero else "> 0"
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number {what}, got {value!r}") from None
    if not (math.isfinite(v) and (v >= 0.0 if allow_zero else v > 0.0)):
        raise ValueError(f"{name} must be a finite number {what}, got {value!r}")
    return v


def _batch(arr, name: str, width: int | tuple) -> np.ndarray:
    """arr as a C-contiguous float64 array of shape (N, width) (finiteness not checked)."""
    a = np.ascontiguousarray(arr, dtype=np.float64)
    widths = width if isinstance(width, tuple) else (width,)
    if a.ndim != 2 or a.shape[1] not in widths:
        want = " or ".join(f"(N, {w})" for w in widths)
        raise ValueError(f"{name} must have shape {want} (a batch; N = 1 for one), got {a.shape}")
    return a


def _finite_rows(a, name: str) -> None:
    ok = np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1)
    if not ok.all():
        bad = np.flatnonzero(~ok)[:5].tolist()
        raise ValueError(f"{name} must be finite; non-finite values in row(s) {bad}")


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
        tangent plane and normalised ("north"), or the x axis where |u_z| >= 0.9; the basis is
        defined and smooth everywhere, poles included, except across the cone |u_z| = 0.9.
    """
    a = _batch(u, "u", 3)
    _finite_rows(a, "u")
    norm = np.linalg.norm(a, axis=1)
    if not np.all(norm > 0):
        raise ValueError("u must be non-zero vectors")
    a = a / norm[:, None]
    e1 = np.empty_like(a)
    e2 = np.empty_like(a)
    for i, (u0, u1, u2) in enumerate(a):
        b = _basis(u0, u1, u2)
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
            raise ValueError(f"system must be a CR3BPSystem, got {system!r}")
        self.system = system
        if isinstance(observer, str):
            if observer not in OBSERVERS:
                raise ValueError(
                    f"observer must be one of {', '.join(map(repr, OBSERVERS))} or a 3-vector in "
                    f"LU, got {observer!r}"
                )
            pos = system.secondary_position if observer == "moon" else system.primary_position
            self.observer = observer
        else:
            try:
                pos = np.array(observer, dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(
                    f"observer must be 'moon', 'earth' or a 3-vector in LU, got {observer!r}"
                ) from None
            if pos.shape != (3,) or not np.all(np.isfinite(pos)):
                raise ValueError(
                    f"observer must be a finite 3-vector in LU (or 'moon', 'earth'), got {observer!r}"
                )
            self.observer = tuple(pos.tolist())
        self.observer_position = np.ascontiguousarray(pos, dtype=np.float64)
        self.range_sigma_km = _positive(range_sigma_km, "range_sigma_km")
        self.los_sigma_arcsec = _positive(los_sigma_arcsec, "los_sigma_arcsec")
        self.range_sigma = float(system.from_km(self.range_sigma_km))
        self.los_sigma = self.los_sigma_arcsec * _ARCSEC
        self.R = np.diag([self.range_sigma**2, self.los_sigma**2, self.los_sigma**2])

    def __repr__(self) -> str:
        return (
            f"MeasurementModel(observer={self.observer!r}, range_sigma_km={self.range_sigma_km}, "
            f"los_sigma_arcsec={self.los_sigma_arcsec}, system={self.system.name!r})"
        )

    def _states(self, states, name):
        s = _batch(states, name, (6, 9))
        _finite_rows(s, name)
        return s

    def _at_observer(self, row, name):
        raise ValueError(f"{name}[{row}] is at the observer {self.observer!r} (range 0)")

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
        w = _batch(noise, "noise", 3)
        if w.shape[0] != s.shape[0]:
            raise ValueError(f"noise must have shape ({s.shape[0]}, 3) like truth, got {w.shape}")
        _finite_rows(w, "noise")
        out = np.empty((s.shape[0], 4))
        bad = _measure_batch(s, w, self.observer_position, self.range_sigma, self.los_sigma, out)
        if bad >= 0:
            self._at_observer(bad, "truth")
        return out

    def _valid_z(self, z, n_rows):
        zz = _batch(z, "z", 4)
        if zz.shape[0] != n_rows:
            raise ValueError(f"z must have shape ({n_rows}, 4), got {zz.shape}")
        _finite_rows(zz, "z")
        bad = _check_z_batch(zz)
        if bad >= 0:
            raise ValueError(f"z[{bad}] = {zz[bad].tolist()}: {_STATUS[_BAD_Z_GEOM][1]}")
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
        bad = _residual_jacobian_batch(s, zz, self.observer_position, res, jac)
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
        bad = _residual_jacobian_batch(s, np.empty((0, 4)), self.observer_position, res, jac)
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
    dt : float
        Control interval, TU (> 0).
    substeps : int
        RK4 substeps per interval (>= 1); the env's truth uses the same count.
    system : CR3BPSystem, optional
        Mass parameter and units; default the paper's Earth-Moon system.
    measurements : MeasurementModel, optional
        Default ``MeasurementModel(system)`` (Moon-centred observer, 1 km, 10 arcsec). Must use the
        same ``system``.
    accel_sigma : float
        Process noise: white acceleration, LU/TU^2 per axis, held constant over each substep (default
        1e-3, the paper's sigma_q = 2.73e-6 m/s^2). Match it to the truth's disturbance.
    estimate_bias : bool
        Add a constant acceleration bias (LU/TU^2) to the state (9 states) and to the model dynamics.
    bias_walk_sigma : float
        Random walk of the bias per substep, LU/TU^2 (default 0: a constant).
    p0 : float
        Initial variance of each of the 6 position/velocity states, nondimensional (LU^2, VU^2;
        default 1e-6, the paper's P0 = 1e-6 I6).
    bias_sigma0 : float
        Initial standard deviation of each bias component, LU/TU^2 (default 1e-3).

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
    #: per-element function, so the choice never changes a bit. On 2 idle cores the parallel one
    #: is 8% faster at N = 2 and 1.6x at N = 4, but loses badly when the cores are busy.
    parallel_threshold = 4

    def __init__(
        self,
        dt: float,
        substeps: int,
        system: CR3BPSystem | None = None,
        measurements: MeasurementModel | None = None,
        accel_sigma: float = 1e-3,
        estimate_bias: bool = False,
        bias_walk_sigma: float = 0.0,
        p0: float = 1e-6,
        bias_sigma0: float = 1e-3,
    ) -> None:
        system = CR3BPSystem.earth_moon() if system is None else system
        if not isinstance(system, CR3BPSystem):
            raise ValueError(f"system must be a CR3BPSystem, got {system!r}")
        measurements = MeasurementModel(system) if measurements is None else measurements
        if not isinstance(measurements, MeasurementModel):
            raise ValueError(f"measurements must be a MeasurementModel, got {measurements!r}")
        if measurements.system != system:
            raise ValueError(
                f"measurements.system ({measurements.system.name}, mu={measurements.system.mu}) "
                f"must equal system ({system.name}, mu={system.mu})"
            )
        if (
            isinstance(substeps, bool)
            or not isinstance(substeps, (int, np.integer))
            or substeps < 1
        ):
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        if not isinstance(estimate_bias, (bool, np.bool_)):
            raise ValueError(f"estimate_bias must be True or False, got {estimate_bias!r}")
        self.system = system
        self.measurements = measurements
        self.dt = _positive(dt, "dt")
        self.substeps = int(substeps)
        self.accel_sigma = _positive(accel_sigma, "accel_sigma", allow_zero=True)
        self.estimate_bias = bool(estimate_bias)
        self.bias_walk_sigma = _positive(bias_walk_sigma, "bias_walk_sigma", allow_zero=True)
        self.p0 = _positive(p0, "p0")
        self.bias_sigma0 = _positive(bias_sigma0, "bias_sigma0")
        self.n_states = 9 if self.estimate_bias else 6
        prm = np.zeros(_N_PRM)
        prm[_I_MU] = system.mu
        prm[_I_H] = self.dt / self.substeps
        prm[_I_Q] = self.accel_sigma**2
        prm[_I_WALK2] = self.bias_walk_sigma**2
        prm[_I_R0] = measurements.R[0, 0]
        prm[_I_R1] = measurements.R[1, 1]
        prm[_I_OX : _I_OX + 3] = measurements.observer_position
        self._prm = prm
        self._no_z = np.zeros((1, 4))
        self._no_dt = np.empty(0)
        log.debug(
            "EKF: %d states, dt %.4f days in %d substeps, accel sigma %.3g m/s^2, %r",
            self.n_states,
            system.to_days(self.dt),
            self.substeps,
            system.to_mps2(self.accel_sigma),
            measurements,
        )

    def __repr__(self) -> str:
        return (
            f"EKF(dt={self.dt}, substeps={self.substeps}, accel_sigma={self.accel_sigma}, "
            f"estimate_bias={self.estimate_bias}, bias_walk_sigma={self.bias_walk_sigma}, "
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
        t = _batch(truth, "truth", 6)
        _finite_rows(t, "truth")
        n = t.shape[0]
        if isinstance(rng, np.random.Generator):
            w = rng.standard_normal((n, 6))
        elif isinstance(rng, Sequence) and all(isinstance(g, np.random.Generator) for g in rng):
            if len(rng) != n:
                raise ValueError(f"rng must hold {n} Generators (one per row), got {len(rng)}")
            w = np.stack([g.standard_normal(6) for g in rng])
        else:
            raise ValueError(
                f"rng must be a numpy.random.Generator or a sequence of them, got {type(rng)!r}"
            )
        x0 = np.zeros((n, self.n_states))
        x0[:, :6] = t + math.sqrt(self.p0) * w
        return x0, self.initial_covariance(n)

    # -------------------------------------------------------------------------------- stepping
    def _run(self, x, P, z, dt, mode):
        n = self.n_states
        xa = np.ascontiguousarray(x, dtype=np.float64)
        if xa.ndim != 2 or xa.shape[1] != n:
            raise ValueError(
                f"x must have shape (N, {n}) for this {n}-state filter (a batch; N = 1 for one), "
                f"got {xa.shape}"
            )
        m = xa.shape[0]
        Pa = np.ascontiguousarray(P, dtype=np.float64)
        if Pa.shape != (m, n, n):
            raise ValueError(f"P must have shape ({m}, {n}, {n}) to match x, got {Pa.shape}")
        if z is None:
            za = self._no_z if m == 1 else np.zeros((m, 4))
        else:
            za = np.ascontiguousarray(z, dtype=np.float64)
            if za.shape != (m, 4):
                raise ValueError(
                    f"z must have shape ({m}, 4) ([range LU, LOS unit vector] per row), got {za.shape}"
                )
        if dt is None:
            hs = self._no_dt
        else:
            d = np.asarray(dt, dtype=np.float64)
            if d.shape not in ((), (m,)) or not np.all(np.isfinite(d) & (d > 0)):
                raise ValueError(f"dt must be finite and > 0 (TU), a number or ({m},), got {dt!r}")
            hs = np.full(m, d) / self.substeps
        xo = np.empty_like(xa)
        Po = np.empty_like(Pa)
        nis = np.empty(m)
        status = np.empty(m, dtype=np.int64)
        kernel = _ekf_parallel if m >= self.parallel_threshold else _ekf_serial
        if kernel(xa, Pa, za, self._prm, hs, self.substeps, mode, xo, Po, nis, status):
            rows = np.flatnonzero(status)
            code = int(status[rows[0]])
            exc, msg = _STATUS[code]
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
        return self._run(x, P, z, dt, _MODE_STEP)

    def predict(self, x, P, dt=None) -> tuple[np.ndarray, np.ndarray]:
        """Time update over one interval (``dt`` as in :meth:`step`).

        Returns (x (N, n_states), P (N, n_states, n_states)).
        """
        xo, Po, _ = self._run(x, P, None, dt, _MODE_PREDICT)
        return xo, Po

    def update(self, x, P, z) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Measurement update only (no propagation): returns (x, P, nis) as :meth:`step`."""
        return self._run(x, P, z, None, _MODE_UPDATE)

    def iterated_update(self, x, P, z):
        """The iterated EKF's measurement update (Gauss-Newton on the measurement, the prior fixed):
        for a prior so wide that one linearisation is poor, as the paper's P0 = 1e-6 I6 is
        (384 km and 1 m/s), where a plain update leaves tens of km of error near the Moon.

        x_{i+1} = x0 + K_i (r_i - H_i (x0 - x_i)), K_i = P0 H_i^T (H_i P0 H_i^T + R)^-1, with r_i
        and H_i the residual and Jacobian at x_i, for at most 10 relinearisations or until the step
        is below 1e-12; the covariance is the Joseph form at the last linearisation. Returns
        (x, P, nis) as :meth:`update` (the NIS of the prior). The same kernel as every update.
        """
        return self._run(x, P, z, None, _MODE_UPDATE | _MODE_ITERATE)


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
        NEES over the first m states, using the marginal covariance P[:m, :m].
    """
    x = np.asarray(x_est, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] < 6:
        raise ValueError(f"x_est must have shape (N, n) with n >= 6, got {x.shape}")
    n_rows, n = x.shape
    Pa = np.asarray(P, dtype=np.float64)
    if Pa.shape != (n_rows, n, n):
        raise ValueError(f"P must have shape ({n_rows}, {n}, {n}) to match x_est, got {Pa.shape}")
    t = np.asarray(truth, dtype=np.float64)
    if t.ndim != 2 or t.shape[0] != n_rows or t.shape[1] not in (6, n):
        raise ValueError(f"truth must have shape ({n_rows}, 6) or ({n_rows}, {n}), got {t.shape}")
    for a, name in ((x, "x_est"), (Pa, "P"), (t, "truth")):
        _finite_rows(a, name)
    m = t.shape[1]
    e = x[:, :m] - t
    try:
        L = np.linalg.cholesky(Pa[:, :m, :m])
    except np.linalg.LinAlgError:
        raise ValueError("P must be positive definite") from None
    w = np.linalg.solve(L, e[..., None])[..., 0]
    return np.einsum("ij,ij->i", w, w)
