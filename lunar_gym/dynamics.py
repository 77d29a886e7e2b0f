"""CR3BP equations of motion, their Jacobian, the Jacobi constant, libration points and flows.

All quantities are nondimensional (LU, TU, VU; rotating frame centred at the barycentre, Earth at
(-mu, 0, 0), Moon at (1 - mu, 0, 0)). A state is ``[x, y, z, vx, vy, vz]``.

One source for each equation
----------------------------
:func:`cr3bp_acceleration` and :func:`cr3bp_potential_hessian` are written in plain arithmetic on
scalars. Numba compiles them into the numeric kernels (fixed-step RK4 for states and STMs, scalar
and batched) and the very same Python functions, called on CasADi symbols, build the symbolic model
(:func:`casadi_eom`, :func:`casadi_rk4`). A test holds the two equal.

Two propagators
---------------
* :func:`propagate` -- high accuracy, for orbit design: heyoka's Taylor integrator (tolerance 1e-16)
  with the variational equations for the state-transition matrix. mu is a runtime parameter, so one
  compiled integrator serves every mass ratio; heyoka caches the compiled code on disk.
* :func:`rk4_flow`, :func:`rk4_flow_stm`, :func:`rk4_flow_batch` -- fixed-step RK4 with ``n_steps``
  substeps per interval, shared by the environment's truth model, the EKF and the NMPC's model. The STM
  returned is the exact Jacobian of the discrete RK4 map (internal differentiation), not an
  approximation of the continuous one. An optional acceleration held constant over each substep
  (``accel``, shape ``(n_steps, 3)``) models disturbances.
"""

from __future__ import annotations

import math
import threading

import numba
import numpy as np

from lunar_gym.system import check_mu

__all__ = [
    "cr3bp_acceleration",
    "cr3bp_potential_hessian",
    "eom",
    "jacobian",
    "jacobi_constant",
    "libration_points",
    "propagate",
    "rk4_flow",
    "rk4_flow_stm",
    "rk4_flow_batch",
    "rk4_flow_stm_batch",
    "casadi_eom",
    "casadi_rk4",
    "check_mu",
    "check_states",
]


# --------------------------------------------------------------------------------------- validation
def check_states(states, name: str = "state") -> np.ndarray:
    """Return ``states`` as a float64 array of shape (..., 6), or raise ``ValueError``."""
    arr = np.asarray(states, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 6:
        raise ValueError(f"{name} must have shape (6,) or (n, 6), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr.reshape(-1, 6)).all(axis=1)).ravel()[:5]
        raise ValueError(f"{name} must be finite; non-finite entries in row(s) {bad.tolist()}")
    return arr


# ------------------------------------------------------------------- the equations (one source each)
def cr3bp_acceleration(x, y, z, vx, vy, vz, mu):
    """Acceleration of the CR3BP in the rotating frame, as plain arithmetic.

    Works on floats (compiled by numba) and on CasADi symbols alike.
    """
    m1 = 1.0 - mu
    dx1 = x + mu
    dx2 = x - m1
    yz2 = y * y + z * z
    r1s = dx1 * dx1 + yz2
    r2s = dx2 * dx2 + yz2
    r1_3 = 1.0 / (r1s * r1s**0.5)
    r2_3 = 1.0 / (r2s * r2s**0.5)
    g1 = m1 * r1_3
    g2 = mu * r2_3
    ax = 2.0 * vy + x - g1 * dx1 - g2 * dx2
    ay = -2.0 * vx + y - (g1 + g2) * y
    az = -(g1 + g2) * z
    return ax, ay, az


def cr3bp_potential_hessian(x, y, z, mu):
    """Second derivatives of the effective potential: (Uxx, Uyy, Uzz, Uxy, Uxz, Uyz).

    The Jacobian of the equations of motion is [[0, I], [U, 2 Omega]] with Omega = [[0, 1, 0],
    [-1, 0, 0], [0, 0, 0]]. Plain arithmetic, shared by numba and CasADi.
    """
    m1 = 1.0 - mu
    dx1 = x + mu
    dx2 = x - m1
    yz2 = y * y + z * z
    r1s = dx1 * dx1 + yz2
    r2s = dx2 * dx2 + yz2
    i1 = 1.0 / r1s
    i2 = 1.0 / r2s
    a1 = m1 * i1 / r1s**0.5
    a2 = mu * i2 / r2s**0.5
    b1 = 3.0 * a1 * i1
    b2 = 3.0 * a2 * i2
    uxx = 1.0 - a1 - a2 + b1 * dx1 * dx1 + b2 * dx2 * dx2
    uyy = 1.0 - a1 - a2 + (b1 + b2) * y * y
    uzz = -a1 - a2 + (b1 + b2) * z * z
    uxy = (b1 * dx1 + b2 * dx2) * y
    uxz = (b1 * dx1 + b2 * dx2) * z
    uyz = (b1 + b2) * y * z
    return uxx, uyy, uzz, uxy, uxz, uyz


_acc = numba.njit(cache=True, inline="always")(cr3bp_acceleration)
_hess = numba.njit(cache=True, inline="always")(cr3bp_potential_hessian)


# -------------------------------------------------------------------------------- numeric kernels
@numba.njit(cache=True, error_model="numpy")
def _eom_batch(states, mu, out):
    for i in range(states.shape[0]):
        s = states[i]
        ax, ay, az = _acc(s[0], s[1], s[2], s[3], s[4], s[5], mu)
        out[i, 0] = s[3]
        out[i, 1] = s[4]
        out[i, 2] = s[5]
        out[i, 3] = ax
        out[i, 4] = ay
        out[i, 5] = az


@numba.njit(cache=True, error_model="numpy")
def _jacobian_batch(states, mu, out):
    for i in range(states.shape[0]):
        s = states[i]
        uxx, uyy, uzz, uxy, uxz, uyz = _hess(s[0], s[1], s[2], mu)
        a = out[i]
        a[:, :] = 0.0
        a[0, 3] = 1.0
        a[1, 4] = 1.0
        a[2, 5] = 1.0
        a[3, 0] = uxx
        a[3, 1] = uxy
        a[3, 2] = uxz
        a[4, 0] = uxy
        a[4, 1] = uyy
        a[4, 2] = uyz
        a[5, 0] = uxz
        a[5, 1] = uyz
        a[5, 2] = uzz
        a[3, 4] = 2.0
        a[4, 3] = -2.0


@numba.njit(cache=True, inline="always", error_model="numpy")
def _sun_acc(x, y, z, sun, t):
    """Bicircular Sun: direct minus indirect (barycentre) acceleration at time t.

    ``sun`` = (mass m_s in Earth-Moon masses, distance a_s in LU, rate w_s of its direction in the
    rotating frame, rad/TU, phase at t = 0 of the interval, rad).
    """
    th = sun[3] + sun[2] * t
    xs = sun[1] * math.cos(th)
    ys = sun[1] * math.sin(th)
    dx, dy = x - xs, y - ys
    d2 = dx * dx + dy * dy + z * z
    g = sun[0] / (d2 * math.sqrt(d2))
    k = sun[0] / (sun[1] * sun[1] * sun[1])
    return -g * dx - k * xs, -g * dy - k * ys, -g * z


@numba.njit(cache=True, inline="always", error_model="numpy")
def _deriv(s0, s1, s2, s3, s4, s5, mu, ex, ey, ez, sun, t):
    ax, ay, az = _acc(s0, s1, s2, s3, s4, s5, mu)
    if sun is not None:  # pruned at compile time when the Sun is off (sun=None)
        bx, by, bz = _sun_acc(s0, s1, s2, sun, t)
        ax += bx
        ay += by
        az += bz
    return s3, s4, s5, ax + ex, ay + ey, az + ez


@numba.njit(cache=True, error_model="numpy")
def _rk4_core(s, h, n, mu, acc, sun, out):
    """n RK4 steps of size h from s into out (length 6).

    acc is (n, 3) or (0, 3): an extra acceleration held over each substep; sun is (4,), see
    :func:`_sun_acc`, or None.
    """
    x0, x1, x2, x3, x4, x5 = s[0], s[1], s[2], s[3], s[4], s[5]
    use_acc = acc.shape[0] > 0
    hh = 0.5 * h
    h6 = h / 6.0
    for k in range(n):
        if use_acc:
            ex, ey, ez = acc[k, 0], acc[k, 1], acc[k, 2]
        else:
            ex = ey = ez = 0.0
        t = k * h
        a0, a1, a2, a3, a4, a5 = _deriv(x0, x1, x2, x3, x4, x5, mu, ex, ey, ez, sun, t)
        b0, b1, b2, b3, b4, b5 = _deriv(
            x0 + hh * a0, x1 + hh * a1, x2 + hh * a2, x3 + hh * a3, x4 + hh * a4, x5 + hh * a5,
            mu, ex, ey, ez, sun, t + hh,
        )  # fmt: skip
        c0, c1, c2, c3, c4, c5 = _deriv(
            x0 + hh * b0, x1 + hh * b1, x2 + hh * b2, x3 + hh * b3, x4 + hh * b4, x5 + hh * b5,
            mu, ex, ey, ez, sun, t + hh,
        )  # fmt: skip
        d0, d1, d2, d3, d4, d5 = _deriv(
            x0 + h * c0, x1 + h * c1, x2 + h * c2, x3 + h * c3, x4 + h * c4, x5 + h * c5,
            mu, ex, ey, ez, sun, t + h,
        )  # fmt: skip
        x0 += h6 * (a0 + 2.0 * (b0 + c0) + d0)
        x1 += h6 * (a1 + 2.0 * (b1 + c1) + d1)
        x2 += h6 * (a2 + 2.0 * (b2 + c2) + d2)
        x3 += h6 * (a3 + 2.0 * (b3 + c3) + d3)
        x4 += h6 * (a4 + 2.0 * (b4 + c4) + d4)
        x5 += h6 * (a5 + 2.0 * (b5 + c5) + d5)
    out[0], out[1], out[2], out[3], out[4], out[5] = x0, x1, x2, x3, x4, x5


@numba.njit(cache=True, inline="always", error_model="numpy")
def _var_stage(x, phi, mu, ex, ey, ez, dx, dphi):
    """Derivative of state x (6) and sensitivities phi (6 x m) into dx, dphi.

    Columns 0-5 are the STM; columns 6-8, when present, the sensitivity to the held acceleration
    (forced by its unit input on the velocity rows).
    """
    ax, ay, az = _acc(x[0], x[1], x[2], x[3], x[4], x[5], mu)
    dx[0] = x[3]
    dx[1] = x[4]
    dx[2] = x[5]
    dx[3] = ax + ex
    dx[4] = ay + ey
    dx[5] = az + ez
    uxx, uyy, uzz, uxy, uxz, uyz = _hess(x[0], x[1], x[2], mu)
    for j in range(phi.shape[1]):
        p0, p1, p2, p3, p4, p5 = phi[0, j], phi[1, j], phi[2, j], phi[3, j], phi[4, j], phi[5, j]
        dphi[0, j] = p3
        dphi[1, j] = p4
        dphi[2, j] = p5
        dphi[3, j] = uxx * p0 + uxy * p1 + uxz * p2 + 2.0 * p4
        dphi[4, j] = uxy * p0 + uyy * p1 + uyz * p2 - 2.0 * p3
        dphi[5, j] = uxz * p0 + uyz * p1 + uzz * p2
    for j in range(6, phi.shape[1]):
        dphi[j - 3, j] += 1.0


@numba.njit(cache=True, inline="always", error_model="numpy")
def _axpy_stage(x, phi, c, kx, kp, xt, pt):
    """xt = x + c kx, pt = phi + c kp, without temporaries."""
    for i in range(6):
        xt[i] = x[i] + c * kx[i]
        for j in range(phi.shape[1]):
            pt[i, j] = phi[i, j] + c * kp[i, j]


@numba.njit(cache=True, error_model="numpy")
def _rk4_stm_core(s, h, n, mu, acc, out_x, out_phi):
    """n RK4 steps of state and sensitivities; out_phi is (6, 6) for the STM or (6, 9) for the STM
    and the sensitivity to the held acceleration. Both are exact Jacobians of the discrete map."""
    m = out_phi.shape[1]
    x = s.copy()
    phi = np.zeros((6, m))
    for i in range(6):
        phi[i, i] = 1.0
    xt = np.empty(6)
    pt = np.empty((6, m))
    k1x = np.empty(6)
    k2x = np.empty(6)
    k3x = np.empty(6)
    k4x = np.empty(6)
    k1p = np.empty((6, m))
    k2p = np.empty((6, m))
    k3p = np.empty((6, m))
    k4p = np.empty((6, m))
    use_acc = acc.shape[0] > 0
    hh = 0.5 * h
    h6 = h / 6.0
    for k in range(n):
        if use_acc:
            ex, ey, ez = acc[k, 0], acc[k, 1], acc[k, 2]
        else:
            ex = ey = ez = 0.0
        _var_stage(x, phi, mu, ex, ey, ez, k1x, k1p)
        _axpy_stage(x, phi, hh, k1x, k1p, xt, pt)
        _var_stage(xt, pt, mu, ex, ey, ez, k2x, k2p)
        _axpy_stage(x, phi, hh, k2x, k2p, xt, pt)
        _var_stage(xt, pt, mu, ex, ey, ez, k3x, k3p)
        _axpy_stage(x, phi, h, k3x, k3p, xt, pt)
        _var_stage(xt, pt, mu, ex, ey, ez, k4x, k4p)
        for i in range(6):
            x[i] += h6 * (k1x[i] + 2.0 * (k2x[i] + k3x[i]) + k4x[i])
            for j in range(m):
                phi[i, j] += h6 * (k1p[i, j] + 2.0 * (k2p[i, j] + k3p[i, j]) + k4p[i, j])
    out_x[:] = x
    out_phi[:, :] = phi


@numba.njit(cache=True, error_model="numpy")
def _rk4_rows(states, h, n, mu, acc, sun, out, i0, i1):
    """Rows i0 <= i < i1 of a batch; h is (m,) (one substep length per row)."""
    m = states.shape[0]
    per_acc = acc.shape[0] == m
    if sun is None:
        for i in range(i0, i1):
            _rk4_core(states[i], h[i], n, mu, acc[i] if per_acc else acc[0], None, out[i])
    else:
        per_sun = sun.shape[0] == m
        for i in range(i0, i1):
            a = acc[i] if per_acc else acc[0]
            _rk4_core(states[i], h[i], n, mu, a, sun[i] if per_sun else sun[0], out[i])


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _rk4_batch(states, h, n, mu, acc, sun, out):
    m = states.shape[0]
    for b in numba.prange((m + 7) // 8):
        _rk4_rows(states, h, n, mu, acc, sun, out, 8 * b, min(m, 8 * b + 8))


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _rk4_stm_batch(states, h, n, mu, acc, out_x, out_phi):
    m = states.shape[0]
    per_state = acc.shape[0] == m
    for i in numba.prange(m):
        if per_state:
            _rk4_stm_core(states[i], h, n, mu, acc[i], out_x[i], out_phi[i])
        else:
            _rk4_stm_core(states[i], h, n, mu, acc[0], out_x[i], out_phi[i])


_NO_ACC = np.zeros((0, 3))


def _check_steps(dt, n_steps):
    if not (isinstance(n_steps, (int, np.integer)) and n_steps >= 1):
        raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    dt = float(dt)
    if not math.isfinite(dt):
        raise ValueError(f"dt must be finite, got {dt!r}")
    return dt / int(n_steps), int(n_steps)


def _check_accel(accel, n_steps, batch=None):
    if accel is None:
        return _NO_ACC if batch is None else _NO_ACC[None]
    acc = np.ascontiguousarray(accel, dtype=np.float64)
    want = (n_steps, 3) if batch is None else (batch, n_steps, 3)
    if acc.shape != want:
        raise ValueError(
            f"accel must have shape {want} (one acceleration per substep), got {acc.shape}"
        )
    if not np.all(np.isfinite(acc)):
        raise ValueError("accel must be finite")
    return acc


# ----------------------------------------------------------------------------- public numerics
def eom(states, mu: float) -> np.ndarray:
    """Time derivative of one state (6,) or many (n, 6), nondimensional."""
    mu = check_mu(mu)
    s = check_states(states)
    flat = np.ascontiguousarray(s.reshape(-1, 6))
    out = np.empty_like(flat)
    _eom_batch(flat, mu, out)
    return out.reshape(s.shape)


def jacobian(states, mu: float) -> np.ndarray:
    """Jacobian d(eom)/d(state): (6, 6) for one state or (n, 6, 6) for many."""
    mu = check_mu(mu)
    s = check_states(states)
    flat = np.ascontiguousarray(s.reshape(-1, 6))
    out = np.empty((flat.shape[0], 6, 6))
    _jacobian_batch(flat, mu, out)
    return out.reshape(s.shape[:-1] + (6, 6))


def jacobi_constant(states, mu: float) -> np.ndarray | float:
    """Jacobi constant C = 2 U - v^2 with U = (x^2 + y^2) / 2 + (1 - mu) / r1 + mu / r2."""
    mu = check_mu(mu)
    s = check_states(states)
    x, y, z = s[..., 0], s[..., 1], s[..., 2]
    r1 = np.sqrt((x + mu) ** 2 + y**2 + z**2)
    r2 = np.sqrt((x - 1 + mu) ** 2 + y**2 + z**2)
    c = x**2 + y**2 + 2 * (1 - mu) / r1 + 2 * mu / r2 - np.sum(s[..., 3:] ** 2, axis=-1)
    return float(c) if c.ndim == 0 else c


def libration_points(mu: float) -> np.ndarray:
    """The five libration points, shape (5, 3), rows L1..L5, nondimensional.

    The collinear points solve the quintic for the distance gamma to the nearest primary by Newton's
    method started from Hill's approximation, iterated to machine precision.
    """
    mu = check_mu(mu)
    out = np.zeros((5, 3))

    def solve(f, df, g):
        for _ in range(100):
            step = f(g) / df(g)
            g -= step
            if abs(step) < 1e-16:
                break
        return g

    h = (mu / 3.0) ** (1.0 / 3.0)
    # L1: between the primaries, gamma from the Moon.
    g1 = solve(
        lambda g: (1 - mu) / (1 - g) ** 2 - mu / g**2 - (1 - mu - g),
        lambda g: 2 * (1 - mu) / (1 - g) ** 3 + 2 * mu / g**3 + 1,
        h,
    )
    # L2: beyond the Moon.
    g2 = solve(
        lambda g: (1 - mu) / (1 + g) ** 2 + mu / g**2 - (1 - mu + g),
        lambda g: -2 * (1 - mu) / (1 + g) ** 3 - 2 * mu / g**3 - 1,
        h,
    )
    # L3: beyond the Earth, gamma from the Earth.
    g3 = solve(
        lambda g: (1 - mu) / g**2 + mu / (1 + g) ** 2 - (mu + g),
        lambda g: -2 * (1 - mu) / g**3 - 2 * mu / (1 + g) ** 3 - 1,
        1.0 - 7.0 * mu / 12.0,
    )
    out[0, 0] = 1 - mu - g1
    out[1, 0] = 1 - mu + g2
    out[2, 0] = -mu - g3
    out[3] = [0.5 - mu, math.sqrt(3) / 2, 0.0]
    out[4] = [0.5 - mu, -math.sqrt(3) / 2, 0.0]
    return out


def _check_sun(sun, batch=None):
    """(4,) or (batch, 4) Sun parameters, see :func:`rk4_flow`; None switches the Sun off."""
    if sun is None:
        return None
    arr = np.ascontiguousarray(sun, dtype=np.float64)
    ok = arr.shape == (4,) if batch is None else arr.shape in ((4,), (batch, 4))
    if not ok or not np.all(np.isfinite(arr)):
        want = "(4,)" if batch is None else f"(4,) or ({batch}, 4)"
        raise ValueError(f"sun must be finite with shape {want}, got {arr.shape}")
    if arr.ndim == 1 and batch is not None:
        arr = arr[None]
    if np.any(arr[..., 0] < 0) or np.any(arr[..., 1] <= 0):
        raise ValueError("sun mass must be >= 0 and its distance > 0")
    return arr


def _finite(out, what: str = "RK4 propagation"):
    """Return ``out``, or raise if a propagation produced non-finite numbers (hit a primary)."""
    if not np.all(np.isfinite(out)):
        raise FloatingPointError(f"{what} produced a non-finite state (collision with a primary?)")
    return out


def _one_state(state, name):
    s = check_states(state)
    if s.shape != (6,):
        raise ValueError(f"state must have shape (6,), got {s.shape}; use {name}_batch for many")
    return np.ascontiguousarray(s)


def rk4_flow(state, dt: float, n_steps: int, mu: float, accel=None, sun=None) -> np.ndarray:
    """Propagate one state (6,) over ``dt`` TU with ``n_steps`` fixed RK4 substeps.

    Parameters
    ----------
    accel : array (n_steps, 3), optional
        Extra acceleration, LU/TU^2, held constant over each substep.
    sun : array (4,), optional
        Bicircular Sun (truth models only): (mass in Earth-Moon masses, distance in LU, rate of its
        direction in the rotating frame in rad/TU, its angle from +x at the start of the interval).
    """
    h, n = _check_steps(dt, n_steps)
    out = np.empty(6)
    s = _one_state(state, "rk4_flow")
    _rk4_core(s, h, n, check_mu(mu), _check_accel(accel, n), _check_sun(sun), out)
    return _finite(out)


def rk4_flow_stm(state, dt: float, n_steps: int, mu: float, accel=None, accel_sensitivity=False):
    """Like :func:`rk4_flow` (no Sun), also returning the Jacobian of the discrete RK4 map.

    Returns (x, stm (6, 6)), or with ``accel_sensitivity`` (x, stm, dx/da (6, 3)): the sensitivity of
    the final state to a constant acceleration added over the whole interval (e.g. a bias).
    """
    h, n = _check_steps(dt, n_steps)
    x = np.empty(6)
    phi = np.empty((6, 9 if accel_sensitivity else 6))
    s = _one_state(state, "rk4_flow_stm")
    _rk4_stm_core(s, h, n, check_mu(mu), _check_accel(accel, n), x, phi)
    _finite(phi)
    return (x, phi[:, :6].copy(), phi[:, 6:].copy()) if accel_sensitivity else (x, phi)


def rk4_flow_batch(states, dt, n_steps: int, mu: float, accel=None, sun=None) -> np.ndarray:
    """Propagate many states (m, 6) in parallel.

    ``dt`` is one interval (TU) or one per state (m,); ``accel`` (m, n_steps, 3); ``sun`` (4,) or
    (m, 4). Batches of up to 8 run serially (the same per-row code, so results do not depend on
    the batch).
    """
    s = np.ascontiguousarray(check_states(states, "states").reshape(-1, 6))
    m = s.shape[0]
    dts = np.broadcast_to(np.asarray(dt, dtype=np.float64), (m,))
    if not np.all(np.isfinite(dts)):
        raise ValueError(f"dt must be finite, got {dt!r}")
    n = _check_steps(1.0, n_steps)[1]
    h = np.ascontiguousarray(dts / n)
    out = np.empty_like(s)
    args = (s, h, n, check_mu(mu), _check_accel(accel, n, m), _check_sun(sun, m), out)
    if m <= 8:
        _rk4_rows(*args, 0, m)
    else:
        _rk4_batch(*args)
    return _finite(out)


def rk4_flow_stm_batch(
    states, dt: float, n_steps: int, mu: float, accel=None, accel_sensitivity=False
):
    """Propagate many states (m, 6) and their STMs (m, 6, 6) (and dx/da (m, 6, 3)) in parallel."""
    h, n = _check_steps(dt, n_steps)
    s = np.ascontiguousarray(check_states(states, "states").reshape(-1, 6))
    x = np.empty_like(s)
    phi = np.empty((s.shape[0], 6, 9 if accel_sensitivity else 6))
    _rk4_stm_batch(s, h, n, check_mu(mu), _check_accel(accel, n, s.shape[0]), x, phi)
    _finite(phi)
    if accel_sensitivity:
        return x, phi[:, :, :6].copy(), phi[:, :, 6:].copy()
    return x, phi


# ----------------------------------------------------------------------- high-accuracy propagator
_TAYLOR_TOL = 1e-16
_local = threading.local()


def _build_taylor(with_stm: bool):
    """A heyoka Taylor integrator for the CR3BP (mu = par[0]), optionally with variational eqs.

    heyoka caches the compiled code on disk, so building one costs about 0.2 s after the first.
    """
    import heyoka as hy

    x, y, z, vx, vy, vz = hy.make_vars("x", "y", "z", "vx", "vy", "vz")
    ax, ay, az = cr3bp_acceleration(x, y, z, vx, vy, vz, hy.par[0])
    sys = [(x, vx), (y, vy), (z, vz), (vx, ax), (vy, ay), (vz, az)]
    n = 6
    if with_stm:
        sys = hy.var_ode_sys(sys, hy.var_args.vars, order=1)
        n = 42
    return hy.taylor_adaptive(sys, [0.0] * n, pars=[0.1], tol=_TAYLOR_TOL, compact_mode=False)


def _integrator(with_stm: bool):
    """This thread's integrator (heyoka integrators are stateful: one per thread)."""
    cache = _local.__dict__
    if with_stm not in cache:
        cache[with_stm] = _build_taylor(with_stm)
    return cache[with_stm]


def propagate(state, t, mu: float, stm: bool = False, t_eval=None):
    """High-accuracy propagation (heyoka Taylor integrator, tolerance 1e-16).

    Parameters
    ----------
    state : array (6,)
        Initial state, nondimensional.
    t : float
        Final time, TU (may be negative).
    mu : float
        Mass parameter.
    stm : bool
        Also return the 6x6 state-transition matrix at ``t`` (variational equations).
    t_eval : array, optional
        Times (TU, monotone from 0 towards ``t``) at which to return states; then the result is an
        array (len(t_eval), 6) of states (and (len, 6, 6) STMs with ``stm``).

    Returns
    -------
    state at t, or (state, stm), or arrays on ``t_eval``.
    """
    mu = check_mu(mu)
    s = check_states(state)
    if s.shape != (6,):
        raise ValueError(f"state must have shape (6,), got {s.shape}")
    t = float(t)
    if not math.isfinite(t):
        raise ValueError(f"t must be finite, got {t!r}")
    ta = _integrator(stm)
    ta.time = 0.0
    ta.pars[0] = mu
    ta.state[:6] = s
    if stm:
        ta.state[6:] = np.eye(6).ravel()
    if t_eval is None:
        res = ta.propagate_until(t)
        _check_outcome(res[0])
        if stm:
            return ta.state[:6].copy(), ta.state[6:].reshape(6, 6).copy()
        return ta.state[:6].copy()
    grid = np.asarray(t_eval, dtype=np.float64).ravel()
    if grid.size and not np.all(np.isfinite(grid)):
        raise ValueError("t_eval must be finite")
    prepend = grid.size == 0 or grid[0] != 0.0
    if prepend:  # heyoka's grid must start at the current time
        grid = np.concatenate([[0.0], grid])
    res = ta.propagate_grid(grid)
    _check_outcome(res[0])
    out = res[-1][1:] if prepend else res[-1]
    if stm:
        return out[:, :6].copy(), out[:, 6:].reshape(-1, 6, 6).copy()
    return out[:, :6].copy()


def _check_outcome(outcome) -> None:
    import heyoka as hy

    if outcome not in (hy.taylor_outcome.time_limit,):
        raise RuntimeError(f"high-accuracy propagation failed: {outcome} (collision or blow-up?)")


# ------------------------------------------------------------------------------- CasADi versions
def casadi_eom(mu: float):
    """The CR3BP right-hand side as a CasADi ``Function('cr3bp_eom', [x(6)], [xdot(6)])``."""
    import casadi as ca

    mu = check_mu(mu)
    s = ca.SX.sym("x", 6)
    ax, ay, az = cr3bp_acceleration(s[0], s[1], s[2], s[3], s[4], s[5], mu)
    return ca.Function(
        "cr3bp_eom", [s], [ca.vertcat(s[3], s[4], s[5], ax, ay, az)], ["x"], ["xdot"]
    )


def _casadi_rk4_substep(mu: float):
    """One RK4 substep as SX: ``Function('rk4_step', [x(6), h, a(3)], [x+(6)])``.

    ``a`` is an extra acceleration (LU/TU^2) held over the substep (e.g. an estimated bias).
    """
    import casadi as ca

    f = casadi_eom(mu)
    x, h, a = ca.SX.sym("x", 6), ca.SX.sym("h"), ca.SX.sym("a", 3)
    extra = ca.vertcat(0, 0, 0, a)

    def rhs(v):
        return f(v) + extra

    k1 = rhs(x)
    k2 = rhs(x + 0.5 * h * k1)
    k3 = rhs(x + 0.5 * h * k2)
    k4 = rhs(x + h * k3)
    xf = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("rk4_step", [x, h, a], [xf], ["x", "h", "a"], ["xf"])


def casadi_rk4(mu: float, dt: float | None, n_steps: int, accel: bool = False):
    """The fixed-step RK4 flow as a CasADi ``Function('cr3bp_rk4', [x(6), dv(3)], [x+(6)])``.

    The impulse ``dv`` (VU) is added to the velocity at the start of the interval, then ``n_steps``
    RK4 substeps cover ``dt`` TU -- the same discretisation as :func:`rk4_flow`. One substep is an SX
    function and the substeps are an MX ``fold`` over it, so the loop stays a loop (generated code
    does not grow with ``n_steps``). With ``dt=None`` the interval is a further input,
    ``[x, dv, dt]`` (e.g. a solver parameter); with ``accel`` a constant extra acceleration
    ``a`` (LU/TU^2) over the whole interval is the last input.
    """
    import casadi as ca

    n = _check_steps(1.0 if dt is None else dt, n_steps)[1]
    step = _casadi_rk4_substep(mu)
    xs, dv = ca.MX.sym("x0", 6), ca.MX.sym("dv", 3)
    tau = ca.MX.sym("dt") if dt is None else ca.MX(float(dt))
    a = ca.MX.sym("a", 3) if accel else ca.MX.zeros(3)
    x0 = ca.vertcat(xs[:3], xs[3:] + dv)
    h = tau / n
    xf = step.fold(n)(x0, ca.repmat(h, 1, n), ca.repmat(a, 1, n)) if n > 1 else step(x0, h, a)
    inputs, names = [xs, dv], ["x", "dv"]
    if dt is None:
        inputs, names = inputs + [tau], names + ["dt"]
    if accel:
        inputs, names = inputs + [a], names + ["a"]
    return ca.Function("cr3bp_rk4", inputs, [xf], names, ["xf"])


def casadi_rk4_stm(mu: float, n_steps: int):
    """The RK4 flow and its STM: ``Function('cr3bp_rk4_stm', [x, dv, dt, a], [x+, stm])``.

    As :func:`casadi_rk4` with ``dt=None, accel=True``; ``stm`` (6 x 6) is the exact Jacobian of the
    discrete map with respect to the state just after the impulse (so d x+ / d dv is its last three
    columns), propagated substep by substep as the numeric :func:`rk4_flow_stm` does.
    """
    import casadi as ca

    n = _check_steps(1.0, n_steps)[1]
    step = _casadi_rk4_substep(mu)
    x, h, a = ca.SX.sym("x", 6), ca.SX.sym("h"), ca.SX.sym("a", 3)
    phi = ca.SX.sym("phi", 6, 6)
    xf = step(x, h, a)
    aug = ca.Function(
        "rk4_stm_step", [ca.vertcat(x, ca.vec(phi)), h, a],
        [ca.vertcat(xf, ca.vec(ca.mtimes(ca.jacobian(xf, x), phi)))],
    )  # fmt: skip
    xs, dv, tau, acc = ca.MX.sym("x0", 6), ca.MX.sym("dv", 3), ca.MX.sym("dt"), ca.MX.sym("a", 3)
    z0 = ca.vertcat(xs[:3], xs[3:] + dv, ca.vec(ca.DM.eye(6)))
    zf = (
        aug.fold(n)(z0, ca.repmat(tau / n, 1, n), ca.repmat(acc, 1, n))
        if n > 1
        else aug(z0, tau, acc)
    )
    return ca.Function(
        "cr3bp_rk4_stm", [xs, dv, tau, acc], [zf[:6], ca.reshape(zf[6:], 6, 6)],
        ["x", "dv", "dt", "a"], ["xf", "stm"],
    )  # fmt: skip
