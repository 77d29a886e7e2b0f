"""Fuel of the NMPC strategies on identical seeds and disturbances, every registered env.

    python benchmarks/nmpc_fuel.py [--envs L2Halo-v0,...] [--disturbances paper,paper_biased]
                                   [--seeds 5] [--revs 10] [--past-nc hold,coast]
                                   [--bases default,paper] [--solver gauss_newton] [--json out.json]

For every env, disturbance and past-Nc rule, each strategy flies the same seeds (same initial
states, same disturbance draws, same measurement noise: the env's generators depend on the seed
only, never on the actions). Prints total dV (mean over seeds, m/s), the ratio of each strategy's
dV to ``reference_trajectory``'s, the mean and largest distance to the family (a dV means
something only next to the accuracy it buys), successes and the median solve time. ``--bases``
flies the family model's default basis and/or the paper's MPR basis (env argument ``basis``: the
env's distances and the NMPC's prediction both use it); ``--solver`` the NMPC's solver. Targets (issue 4): fixed_chi / reference_trajectory <= 0.7 under ``paper`` on
L2Halo-v0; variable_chi within 10% of fixed_chi.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import gymnasium as gym

import lunar_gym  # noqa: F401
from controllers.nmpc import STRATEGIES, FamilyNMPC
from lunar_gym.rollout import rollout

ENVS = ["L1Lyapunov-v0", "L2Lyapunov-v0", "L1Halo-v0", "L2Halo-v0", "L1NRHO-v0", "L2NRHO-v0"]


def run(env_id, disturbance, strategy, past_nc, seeds, revs, basis="default", **kw):
    env = gym.make(f"lunar_gym/{env_id}", revolutions=revs, disturbance=disturbance, basis=basis)
    policy = FamilyNMPC(env, strategy=strategy, past_nc=past_nc, **kw)
    return [rollout(env, policy, seed=s).summary for s in range(seeds)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", default=",".join(ENVS))
    ap.add_argument("--disturbances", default="paper,paper_biased")
    ap.add_argument("--strategies", default=",".join(STRATEGIES))
    ap.add_argument("--past-nc", default="hold,coast")
    ap.add_argument("--bases", default="default", help="family-model bases: default and/or paper")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--revs", type=float, default=10)
    ap.add_argument("--np", type=int, default=None, help="prediction horizon (default by family)")
    ap.add_argument("--nc", type=int, default=None, help="control horizon (default by family)")
    ap.add_argument(
        "--solver", default="rti", help="rti (the default), rti_split, gauss_newton or ipopt"
    )
    ap.add_argument("--json")
    args = ap.parse_args()
    rows = []
    nmpc_kw = {k: v for k, v in (("np_", args.np), ("nc", args.nc)) if v is not None}
    nmpc_kw["solver"] = args.solver
    t0 = time.perf_counter()
    print(f"{'env':15} {'disturbance':13} {'basis':7} {'past Nc':7} {'strategy':21} {'dV m/s':>8} "
          f"{'/ref':>6} {'dmean km':>8} {'dmax km':>8} {'ok':>4} {'solve ms':>8}")  # fmt: skip
    cases = [(e, d, b, p) for e in args.envs.split(",") for d in args.disturbances.split(",")
             for b in args.bases.split(",") for p in args.past_nc.split(",")]  # fmt: skip
    for env_id, dist, basis, past in cases:
        res = {
            st: run(env_id, dist, st, past, args.seeds, args.revs, basis, **nmpc_kw)
            for st in args.strategies.split(",")
        }
        ref = res.get("reference_trajectory")
        ref_dv = statistics.mean(r["dv_total_mps"] for r in ref) if ref else float("nan")
        for st, runs in res.items():
            dv = statistics.mean(r["dv_total_mps"] for r in runs)
            row = {
                "env": env_id, "disturbance": dist, "basis": basis, "past_nc": past,
                "strategy": st, "solver": args.solver, "seeds": args.seeds, "revolutions": args.revs,
                "dv_total_mps": dv, "dv_ratio_to_reference": dv / ref_dv,
                "distance_mean_km": statistics.mean(r["distance_mean_km"] for r in runs),
                "distance_max_km": max(r["distance_max_km"] for r in runs),
                "successes": sum(r["success"] for r in runs),
                "solve_ms_median": statistics.median(r["solve_ms_median"] for r in runs),
                "solver_failures": sum(r["solver_failures"] for r in runs),
                "per_seed_dv_mps": [r["dv_total_mps"] for r in runs],
            }  # fmt: skip
            rows.append(row)
            print(
                f"{env_id:15} {dist:13} {basis:7} {past:7} {st:21} {dv:8.2f} "
                f"{row['dv_ratio_to_reference']:6.2f} {row['distance_mean_km']:8.1f} "
                f"{row['distance_max_km']:8.1f} "
                f"{row['successes']:>2}/{args.seeds} {row['solve_ms_median']:8.2f}",
                flush=True,
            )
    print(f"wall {time.perf_counter() - t0:.0f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
