"""Solve time of the NMPC against a plain CasADi ``Opti`` + IPOPT transcription of the same problem.

    python benchmarks/nmpc_speed.py [--env lunar_gym/L2Halo-v0] [--revs 2] [--seed 0]
                                    [--configs A,D] [--solvers gauss_newton,rti]
                                    [--no-baseline] [--compare REF]

For each configuration (A: N_T 10, Np 6, Nc 2; D: N_T 50, Np 10, Nc 4) a closed loop with the
full Gauss-Newton solve (generated C) runs for ``--revs`` revolutions; its solve time per impulse
is timed at the call site (``policy.predict``), median and p95. Every problem it solved (the same
initial state, Ts, sub-manifold, bounds and initial guess) is then solved again by the baseline: the
problem written as a modeller would with ``Opti`` (MX, the RK4 as a fold, the family polynomial as
CasADi SX called symbolically, IPOPT with its exact Hessian, warm-started from the same guess). The
baseline needs the same scaling as the fast solver (impulses in units of the bound, cost in km^2)
or IPOPT stops at the initial guess (measured_floors.md). The first baseline solve of each
sub-manifold, which builds the solver, is left out of its timings. Prints medians, the speed ratio
(target >= 100x) and the largest difference between the two solvers' first impulses.
``--no-baseline`` times the fast solver alone (as ``--compare REF`` does, against another tree).
``--solvers`` also times the real-time iteration (``solver="rti"``, and ``"rti_split"``, its
preparation and feedback phases) on the same closed loop, with its ratio to the full Gauss-Newton
solve's median in the same run and the share of samples that kept the single iteration (target,
issue 13: RTI median <= 0.1 ms at configuration A). The loop calls ``policy.prepare()`` after each
action, timed apart: for ``"rti_split"`` the call-site time of ``predict`` is the feedback phase
(from the observation to the action) and the preparation is printed beside it, with both
phases' sum per sample.
"""

from __future__ import annotations

import argparse
import statistics
import time

import casadi as ca
import gymnasium as gym
import numpy as np
from _util import record, run

import lunar_gym  # noqa: F401
from controllers.nmpc import FamilyNMPC
from lunar_gym import dynamics

CONFIGS = {"A": (10, 6, 2), "D": (50, 10, 4)}


def closed_loop(env, policy, revs, seed):
    """Run the fast NMPC; record each problem it solved and its solution. Returns the solve times
    (ms), the preparation times (ms, zero but for the split RTI), the problems and the share of
    samples that kept one real-time iteration."""
    problems = []
    real = policy._solve

    def recording(w0, *args):
        out = real(w0, *args)
        problems.append((w0.copy(), policy._p.copy(), policy._lb.copy(), policy._ub.copy(),
                         policy._p_piece, out[0].copy()))  # fmt: skip
        return out

    policy._solve = recording
    obs, _ = env.reset(seed=seed)
    policy.reset()
    times, prepared, single = [], [], []
    prepare = getattr(policy, "prepare", None)  # (None in trees older than the split RTI)
    steps = int(round(revs * env.unwrapped.config.impulses_per_rev))
    for _ in range(steps):
        t0 = time.perf_counter()
        action, _ = policy.predict(obs)
        t1 = time.perf_counter()
        if prepare is not None:  # the split RTI's preparation phase, between samples
            prepare()
        times.append((t1 - t0) * 1e3)
        prepared.append((time.perf_counter() - t1) * 1e3)
        single.append(policy.last_info[0].get("rti", False))
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    policy._solve = real
    return times, prepared, problems, sum(single) / max(len(single), 1)


class OptiBaseline:
    """The same NLP as ``policy`` written with ``Opti``, one instance per sub-manifold."""

    def __init__(self, policy):
        self.policy = policy
        self._by_piece = {}

    def _build(self, j):
        pol = self.policy
        model, s = pol.model, pol.system
        n_p, nc, n_u, n_chi = pol.np_, pol.nc, pol._n_u, pol._n_chi
        opti = ca.Opti()
        w = opti.variable(pol._n)
        x0, ts = opti.parameter(6), opti.parameter()
        lb, ub = opti.parameter(pol._n), opti.parameter(pol._n)
        centre, half = model.pieces[j].centre, model.pieces[j].halfwidth
        family = model.casadi(j)
        step = dynamics.casadi_rk4(s.mu, None, pol.substeps)
        unit = pol._dv_unit
        km = 1.0 / s.from_km(1.0)
        u = ca.reshape(w[:n_u], 3, nc)
        cost = 0
        x = x0
        for i in range(n_p + 1):
            if i < nc:
                dv = u[:, i] * unit
            elif pol.past_nc == "hold":
                dv = u[:, nc - 1] * unit
            else:
                dv = ca.MX.zeros(3)
            x = step(x, dv, ts)
            chi = centre + half * w[n_u + min(i, n_chi - 1)]
            e = x - family(chi, w[n_u + n_chi + i])
            q = pol._lqt if i == n_p else pol._lq
            cost += ca.sumsqr(ca.mtimes(ca.DM(q) * km, e))
        for i in range(nc):
            cost += ca.sumsqr(ca.mtimes(ca.DM(pol._lr) * km, u[:, i] * unit))
        opti.minimize(cost)
        opti.subject_to(opti.bounded(lb, w, ub))
        opti.solver("ipopt", {"print_time": False},
                    {"print_level": 0, "sb": "yes", "tol": 1e-10, "max_iter": 3000})  # fmt: skip
        return opti, w, x0, ts, lb, ub

    def solve(self, w0, p, lb_v, ub_v, j):
        """Solve one problem; (solution, ms, built) with ``built`` True on the building call."""
        built = j not in self._by_piece
        if built:
            self._by_piece[j] = self._build(j)
        opti, w, x0, ts, lb, ub = self._by_piece[j]
        opti.set_value(x0, p[:6])
        opti.set_value(ts, p[6])
        opti.set_value(lb, lb_v)
        opti.set_value(ub, ub_v)
        opti.set_initial(w, w0)
        t0 = time.perf_counter()
        try:
            sol = opti.solve()
            out = np.asarray(sol.value(w)).ravel()
        except RuntimeError:
            out = np.asarray(opti.debug.value(w)).ravel()
        return out, (time.perf_counter() - t0) * 1e3, built


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="lunar_gym/L2Halo-v0")
    ap.add_argument("--revs", type=float, default=2.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--configs", default="A,D")
    ap.add_argument("--solvers", default="gauss_newton,rti",
                    help="solvers timed on the same loop (the first is the baseline's)")  # fmt: skip
    ap.add_argument("--no-baseline", action="store_true", help="time the fast solver only")
    args = ap.parse_args(argv)
    env = gym.make(args.env, revolutions=max(args.revs, 1.0))
    first, *others = args.solvers.split(",")
    for name in args.configs.split(","):
        n_t, n_p, n_c = CONFIGS[name]
        policy = FamilyNMPC(env, np_=n_p, nc=n_c, substeps=n_t, solver=first)
        closed_loop(env, policy, 0.25, args.seed)  # warm-up (compile, numba caches)
        times, _, problems, _ = closed_loop(env, policy, args.revs, args.seed)
        fast_med = statistics.median(times)
        fast_p95 = float(np.percentile(times, 95))
        record(f"config {name} solve median, ms", fast_med, "ms", higher_is_better=False)
        record(f"config {name} solve p95, ms", fast_p95, "ms", higher_is_better=False)
        print(f"config {name}: N_T {n_t}, Np {n_p}, Nc {n_c}; {len(times)} impulses of {args.env}")
        print(f"  {first} (generated C, at the call site): median {fast_med:.3f} ms, "
              f"p95 {fast_p95:.3f} ms")  # fmt: skip
        for other in others:
            pol = FamilyNMPC(env, np_=n_p, nc=n_c, substeps=n_t, solver=other)
            closed_loop(env, pol, 0.25, args.seed)
            t_other, t_prep, _, share = closed_loop(env, pol, args.revs, args.seed)
            med = statistics.median(t_other)
            record(f"config {name} {other} solve median, ms", med, "ms", higher_is_better=False)
            what = " (the feedback phase)" if other == "rti_split" else ""
            print(f"  {other}{what}: median {med:.3f} ms, p95 "
                  f"{float(np.percentile(t_other, 95)):.3f} ms, {med / fast_med:.2f}x {first}'s "
                  f"median in this run; {100 * share:.0f}% of the samples kept one iteration")  # fmt: skip
            if other == "rti_split":
                prep = statistics.median(t_prep)
                total = statistics.median(np.add(t_other, t_prep))
                record(f"config {name} rti_split preparation median, ms", prep, "ms",
                       higher_is_better=False)  # fmt: skip
                record(f"config {name} rti_split per sample median, ms", total, "ms",
                       higher_is_better=False)  # fmt: skip
                print(f"    its preparation phase (between samples): median {prep:.3f} ms; both "
                      f"phases per sample: median {total:.3f} ms, {total / fast_med:.2f}x "
                      f"{first}'s")  # fmt: skip
        if args.no_baseline:
            continue
        base = OptiBaseline(policy)
        base_ms, diffs = [], []
        for w0, p, lb, ub, j, w_fast in problems:
            w_ref, ms, built = base.solve(w0, p, lb, ub, j)
            if not built:
                base_ms.append(ms)
            diffs.append(float(np.max(np.abs(w_ref[:3] - w_fast[:3]))) * policy.dv_max_mps)
        ref_med = statistics.median(base_ms)
        print(f"  Opti + IPOPT, same problems, warm:          median {ref_med:.1f} ms "
              f"({len(base_ms)} solves)")  # fmt: skip
        print(f"  speed ratio {ref_med / fast_med:.0f}x (target >= 100x); largest first-impulse "
              f"difference {max(diffs) * 1e3:.2e} mm/s")  # fmt: skip


if __name__ == "__main__":
    run(main)
