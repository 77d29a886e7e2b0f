"""EKF speed: one filter step = predict over T/20 of the JPL L2 halo (south branch) with 50 RK4 substeps
(per-substep STM, acceleration sensitivity and covariance) + one range/LOS Joseph update.

Prints medians of repeats: us per step for one env (N = 1) and us per env-step for a batch of 64
(the parallel kernel, and the serial one for comparison), for the 6-state and the 9-state (bias)
filter; the budgets those leave against
the env targets (20,000 steps/s at N = 1, 100,000 env-steps/s at N = 64); and, as the in-run
baseline, the same filter written plainly in numpy (batch of one) with the ratio and the largest
difference between the two after one step.

``--strides`` instead measures the covariance stride (:mod:`lunar_gym.core.ekf`): on the
estimates of env runs of the L1 Lyapunov, L2 halo and L2 NRHO envs (each env's own interval and
substeps), the time update's speed with strides 1 (the covariance over every substep), 2, 4, 5
and 10 against stride 1 in the same run, the state's largest difference (none: the state does not
depend on the stride) and the covariance's largest whitened difference from stride 1's, the
largest eigenvalue of L^-1 (P_k - P_1) L^-T with P_1 = L L^T.

Run: PYTHONPATH=. python benchmarks/navigation_speed.py [--compare REF] [--strides]
"""

from __future__ import annotations

import functools

import numba
import numpy as np
from _util import median_time, record, run

from lunar_gym import dynamics
from lunar_gym.navigation import EKF
from lunar_gym.system import CR3BPSystem

SYSTEM = CR3BPSystem.jpl()
S0 = np.array([1.1648780946517576, 0, -0.11145303634437023, 0, -0.20191923237095796, 0])
PERIOD = 3.3031221822879884
DT, SUBSTEPS = PERIOD / 20, 50
TARGET_SINGLE_US = 1e6 / 20_000  # one env: 20,000 steps/s
TARGET_BATCH_US = 1e6 / 100_000  # 64 envs: 100,000 env-steps/s


# ---------------------------------------------------------------- the same filter, plain numpy
def _deriv_and_jacobian(x, mu, acc):
    ax, ay, az = dynamics.cr3bp_acceleration(*x, mu)
    uxx, uyy, uzz, uxy, uxz, uyz = dynamics.cr3bp_potential_hessian(x[0], x[1], x[2], mu)
    a = np.zeros((6, 6))
    a[:3, 3:] = np.eye(3)
    a[3:, :3] = [[uxx, uxy, uxz], [uxy, uyy, uyz], [uxz, uyz, uzz]]
    a[3, 4], a[4, 3] = 2.0, -2.0
    return np.array([x[3], x[4], x[5], ax + acc[0], ay + acc[1], az + acc[2]]), a


_FORCE = np.hstack([np.zeros((6, 6)), np.vstack([np.zeros((3, 3)), np.eye(3)])])


def _numpy_substep(x, h, mu, acc):
    """One RK4 step with [Phi | G] by internal differentiation (plain numpy)."""
    s = np.hstack([np.eye(6), np.zeros((6, 3))])
    k1, a = _deriv_and_jacobian(x, mu, acc)
    j1 = a @ s + _FORCE
    k2, a = _deriv_and_jacobian(x + 0.5 * h * k1, mu, acc)
    j2 = a @ (s + 0.5 * h * j1) + _FORCE
    k3, a = _deriv_and_jacobian(x + 0.5 * h * k2, mu, acc)
    j3 = a @ (s + 0.5 * h * j2) + _FORCE
    k4, a = _deriv_and_jacobian(x + h * k3, mu, acc)
    j4 = a @ (s + h * j3) + _FORCE
    return x + h / 6 * (k1 + 2 * (k2 + k3) + k4), s + h / 6 * (j1 + 2 * (j2 + j3) + j4)


def _numpy_basis(u):
    a = np.array([0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = a - (a @ u) * u
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(u, e1)


def numpy_step(ekf: EKF, x, P, z):
    """The EKF step for one state, written plainly in numpy."""
    n = x.size
    mu, h = ekf.system.mu, ekf.dt / ekf.substeps
    q = ekf.accel_psd / h  # white noise of PSD accel_psd held over each substep
    x = x.copy()
    b = x[6:9] if n == 9 else np.zeros(3)
    for _ in range(ekf.substeps):
        x[:6], fg = _numpy_substep(x[:6], h, mu, b)
        phi, g = fg[:, :6], fg[:, 6:]
        f = np.eye(n)
        f[:6, :6] = phi
        if n == 9:
            f[:6, 6:] = g
        qd = np.zeros((n, n))
        qd[:6, :6] = q * g @ g.T
        qd[6:, 6:] = ekf.bias_walk_psd * h * np.eye(n - 6)
        P = f @ P @ f.T + qd
    d = x[:3] - ekf.measurements.observer_position
    rho = np.linalg.norm(d)
    u = d / rho
    e1, e2 = _numpy_basis(u)
    proj = (np.eye(3) - np.outer(u, u)) / rho
    H = np.zeros((3, n))
    H[0, :3], H[1, :3], H[2, :3] = u, e1 @ proj, e2 @ proj
    y = np.array([z[0] - rho, e1 @ z[1:], e2 @ z[1:]])
    R = ekf.measurements.R
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    A = np.eye(n) - K @ H
    P = A @ P @ A.T + K @ R @ K.T
    return x + K @ y, 0.5 * (P + P.T), y @ np.linalg.solve(S, y)


# ---------------------------------------------------------------------------------- timings
def _inputs(ekf: EKF, n: int):
    rng = np.random.default_rng(0)
    truth = S0 + 1e-5 * rng.standard_normal((n, 6))
    x, P = ekf.initial_estimate(truth, rng)
    z = ekf.measurements.measure(truth, rng.standard_normal((n, 3)))
    return x, P, z


def _step_time(ekf: EKF, n: int, number: int) -> float:
    x, P, z = _inputs(ekf, n)
    return median_time(lambda: ekf.step(x, P, z), 9, number)


def _numpy_time(ekf: EKF, x, P, z) -> float:
    return median_time(lambda: numpy_step(ekf, x, P, z), 5)


def _env_estimates(env_id: str, episodes: int = 6, steps: int = 40):
    """Estimates, covariances and intervals met in uncontrolled runs of ``env_id``, and its
    filter's substeps."""
    import gymnasium as gym

    import lunar_gym  # noqa: F401  (registers the envs)

    env = gym.make(env_id, tube_radius_km=20_000, filter_covariance_stride=1)
    sim = env.unwrapped._sim
    xs, Ps, dts = [], [], []
    for seed in range(episodes):
        env.reset(seed=seed)
        for _ in range(steps):
            xs.append(sim.state["est"][0].copy())
            Ps.append(sim.state["cov"][0].copy())
            dts.append(float(sim.state["dt"][0]))
            _, _, term, trunc, _ = env.step(np.zeros(3, np.float32))
            if term or trunc:
                break
    return np.array(xs), np.array(Ps), np.array(dts), sim.filter_substeps, sim.accel_psd


def strides() -> None:
    """The covariance stride's speed and difference (see the module docstring)."""
    print(f"{'env':<18} {'stride':>6} {'predict us':>11} {'ratio':>6} {'state diff':>11} "
          f"{'cov diff max':>13} {'median':>9}")  # fmt: skip
    for env_id in ("lunar_gym/L1Lyapunov-v0", "lunar_gym/L2Halo-v0", "lunar_gym/L2NRHO-v0"):
        x, P, dt, substeps, psd = _env_estimates(env_id)
        name = env_id.split("/")[1]
        base = None
        for k in (1, 2, 4, 5, 10):
            ekf = EKF(None, substeps, SYSTEM, accel_psd=psd, covariance_stride=k)
            ekf.parallel_threshold = len(x) + 1  # one thread: the arithmetic, not the threads
            xo, Po = ekf.predict(x, P, dt)
            t = median_time(functools.partial(ekf.predict, x, P, dt), 7, 3) / len(x)
            if base is None:  # stride 1, and its covariance's Cholesky factors inverted
                base = t, xo, Po, np.linalg.inv(np.linalg.cholesky(Po))
            t1, x1, P1, Li = base
            w = np.einsum("nij,njk,nlk->nil", Li, Po - P1, Li)
            err = np.abs(np.linalg.eigvalsh(0.5 * (w + w.transpose(0, 2, 1)))).max(axis=1)
            record(f"{name} predict stride {k}, us", t * 1e6, "us", higher_is_better=False)
            print(f"{name:<18} {k:>6} {t * 1e6:>11.2f} {t1 / t:>5.2f}x "
                  f"{np.abs(xo - x1).max():>11.1e} {err.max():>13.1e} {np.median(err):>9.1e}")  # fmt: skip


def main(argv=None) -> None:
    if argv is not None and "--strides" in argv:
        strides()
        return
    print(
        f"EKF step: dt = T/20 = {DT:.4f} TU ({SYSTEM.to_days(DT):.3f} days), {SUBSTEPS} RK4 "
        f"substeps, 1 range/LOS update; numba threads: {numba.get_num_threads()}"
    )
    print(f"{'case':<44} {'median':>12} {'rate':>16}  budget used")
    rows = {}
    for bias in (False, True):
        ekf = EKF(DT, SUBSTEPS, SYSTEM, estimate_bias=bias)
        label = f"{ekf.n_states}-state"
        t1 = _step_time(ekf, 1, 200)
        t64 = _step_time(ekf, 64, 10) / 64
        ekf.parallel_threshold = 65  # the serial kernel on the same batch, for comparison
        t64_serial = _step_time(ekf, 64, 10) / 64
        del ekf.parallel_threshold
        rows[label] = (ekf, t1)
        record(f"{label} EKF step, N = 1, us", t1 * 1e6, "us", higher_is_better=False)
        record(f"{label} EKF step, N = 64, us per env-step", t64 * 1e6, "us", False)
        print(
            f"{label}, N = 1, per step{'':<24} {t1 * 1e6:>9.1f} us {1 / t1:>10,.0f} /s  "
            f"{t1 * 1e6 / TARGET_SINGLE_US:>5.0%} of {TARGET_SINGLE_US:.0f} us"
        )
        print(
            f"{label}, N = 64, per env-step{'':<20} {t64 * 1e6:>9.2f} us {1 / t64:>10,.0f} /s  "
            f"{t64 * 1e6 / TARGET_BATCH_US:>5.0%} of {TARGET_BATCH_US:.0f} us"
        )
        print(
            f"{label}, N = 64, per env-step, serial kernel{'':<6} {t64_serial * 1e6:>9.2f} us "
            f"{1 / t64_serial:>10,.0f} /s  parallel is {t64_serial / t64:.2f}x faster"
        )
    for label, (ekf, t1) in rows.items():
        x, P, z = _inputs(ekf, 1)
        tn = _numpy_time(ekf, x[0], P[0], z[0])
        xn, Pn, nisn = numpy_step(ekf, x[0], P[0], z[0])
        xk, Pk, nisk = ekf.step(x, P, z)
        diff = max(
            np.abs(xn - xk[0]).max() / np.abs(xn).max(),
            np.abs(Pn - Pk[0]).max() / np.abs(Pn).max(),
            abs(nisn - nisk[0]) / nisn,
        )
        print(
            f"{label}, plain numpy, N = 1{'':<23} {tn * 1e6:>9.0f} us {1 / tn:>10,.0f} /s  "
            f"numba is {tn / t1:.0f}x faster; largest relative difference {diff:.1e}"
        )


if __name__ == "__main__":
    run(main)
