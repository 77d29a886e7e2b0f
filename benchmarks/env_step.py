"""Environment throughput: the full pipeline (truth, disturbance, EKF, projections, reward).

    python benchmarks/env_step.py [--env lunar_gym/L2Halo-v0] [--steps 4000] [--num-envs 64]
                                  [--filter-model rk4|dopri|both] [--filter-tolerance TOL]

Prints the median of repeated runs of steps per second for the single env (through ``gym.make``,
with its wrappers), its time per reset, and env-steps per second for the native vector env, with
Gymnasium's ``Pendulum-v1`` measured in the same run as the machine's yardstick. Targets on a 2-core
machine: single >= 20,000 steps/s, vector (64) >= 100,000 env-steps/s. Steps that reset count as
steps. The yardstick is timed in turn with the env, one Pendulum run before each of the env's
(``--repeats`` rounds of Pendulum, single, vector), and each ratio is the median of the rounds'
own ratios: on a shared machine whose speed drifts within a run, each env run is set against the
yardstick's run beside it, not against one taken a minute before.
``--compare REF`` measures this tree against git revision REF in the same run (``_util``);
``--scaling`` also runs the vector env's batch on one thread and on all of them in turn, in short
segments, for the second thread's ratio (the median of the segments' ratios: on a shared machine
the one-thread speed, and the ratio with it, drift between minutes), and the same ratio for a
plain vectorised arithmetic loop (the machine's own, whatever the env does);
``--bounds`` also runs the vector env without the filter (``navigation=False``) and without the
filter and the disturbance: what is left when those cost nothing, against the same yardstick.
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time
from functools import partial

import gymnasium as gym
import numba
import numpy as np
from _util import median_time, record, run

import lunar_gym  # noqa: F401


def single_rate(env, steps: int, repeats: int) -> float:
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape, dtype=np.float32)
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(action)
            if term or trunc:
                env.reset()
        rates.append(steps / (time.perf_counter() - t0))
    return statistics.median(rates)


def paired_rounds(runs, repeats: int) -> list[tuple[float, ...]]:
    """``repeats`` rounds of one timed run of each of ``runs`` (callables returning a rate), in
    turn: each round's rates were measured beside each other."""
    return [tuple(run() for run in runs) for _ in range(repeats)]


def spread(values, fmt: str = ",.0f", unit: str = "") -> str:
    """The median of ``values`` and their range, as "median (lowest-highest)", each formatted with
    ``fmt`` and followed by ``unit``."""
    lo, mid, hi = (format(f(values), fmt) + unit for f in (min, statistics.median, max))
    return f"{mid} ({lo}-{hi})"


def reset_time(env, resets: int, repeats: int) -> float:
    """Median seconds per ``env.reset()`` (the orbit-determination arc included)."""
    env.reset(seed=0)
    return median_time(env.reset, repeats, resets)


def vector_rate(venv, steps: int, repeats: int) -> float:
    venv.reset(seed=0)
    actions = np.zeros((venv.num_envs, 3), dtype=np.float32)
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            venv.step(actions)
        rates.append(steps * venv.num_envs / (time.perf_counter() - t0))
    return statistics.median(rates)


@numba.njit(nogil=True)
def _arithmetic(x, n):
    """n passes of a multiply-add over x (elementwise, so vectorised): the floating-point units'
    throughput, with x small enough to stay in the L1 cache."""
    for _ in range(n):
        for k in range(x.shape[0]):
            x[k] = x[k] * 0.999999 + 1e-9
    return x[0]


def on_threads(threads: int, run) -> float:
    """``run()`` with the vector env's batch split between ``threads`` threads (numba's thread
    count, which the split reads at every step), the count restored after it."""
    saved = numba.config.NUMBA_NUM_THREADS
    numba.config.NUMBA_NUM_THREADS = threads
    try:
        return run()
    finally:
        numba.config.NUMBA_NUM_THREADS = saved


def machine_scaling(passes: int = 200_000, rounds: int = 8) -> list[float]:
    """How much more arithmetic two threads do than one, in ``rounds`` rounds of the same loop
    alone, then on two threads at once (each its own array), timed in turn: each round's ratio."""
    xs = [np.ones(2048), np.ones(2048)]
    _arithmetic(xs[0], 1)
    ratios = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        _arithmetic(xs[0], passes)
        alone = time.perf_counter() - t0
        threads = [threading.Thread(target=_arithmetic, args=(x, passes)) for x in xs]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        ratios.append(2 * alone / (time.perf_counter() - t0))
    return ratios


#: ``--bounds``: the vector env with parts of the pipeline switched off.
BOUNDS = {
    "no filter": {"navigation": False},
    "no filter, no disturbance": {"navigation": False, "disturbance": "none"},
}


def make_vector(args, **kw):
    """The native vector env of ``args.num_envs`` envs of ``args.env``, warmed up."""
    venv = gym.make_vec(
        args.env, num_envs=args.num_envs, vectorization_mode="vector_entry_point", **kw
    )
    vector_rate(venv, 20, 1)
    return venv


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="lunar_gym/L2Halo-v0")
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--filter-model", choices=("rk4", "dopri", "both"), default="rk4")
    ap.add_argument("--filter-tolerance", type=float, default=None,
                    help="the adaptive model's error control (default: the truth's)")  # fmt: skip
    ap.add_argument("--scaling", action="store_true",
                    help="also time the vector env's batch on one thread, in the same run")  # fmt: skip
    ap.add_argument("--bounds", action="store_true",
                    help="also time the vector env without the filter, and without the filter "
                    "and the disturbance, in the same run")  # fmt: skip
    args = ap.parse_args(argv)
    yardstick = gym.make("Pendulum-v1")
    single_rate(yardstick, 200, 1)
    pendulum_runs = []
    batches = max(args.steps // args.num_envs, 20)  # vector steps per timed run
    models = ("rk4", "dopri") if args.filter_model == "both" else (args.filter_model,)
    rates = {}
    for model in models:
        kw = {} if model == "rk4" else {"filter_model": model}  # rk4: the default, as shipped
        label = args.env if model == "rk4" else f"{args.env} filter_model={model}"
        if model == "dopri" and args.filter_tolerance is not None:
            kw["filter_tolerance"] = args.filter_tolerance
            label += f" filter_tolerance={args.filter_tolerance:g}"
        env = gym.make(args.env, **kw)
        single_rate(env, 200, 1)  # warm-up: numba and heyoka caches
        venv = make_vector(args, **kw)
        runs = paired_rounds((partial(single_rate, yardstick, args.steps, 1),
                              partial(single_rate, env, args.steps, 1),
                              partial(vector_rate, venv, batches, 1)), args.repeats)  # fmt: skip
        pendulum_runs += [r[0] for r in runs]
        single, vec = (statistics.median(r[k] for r in runs) for k in (1, 2))
        single_x, vec_x = (statistics.median(r[k] / r[0] for r in runs) for k in (1, 2))
        reset = reset_time(env, max(args.steps // 10, 20), args.repeats)
        rates[model] = single, vec
        record(f"{label} single env steps/s", single, "steps/s")
        record(f"{label} single env reset us", reset * 1e6, "us", higher_is_better=False)
        record(f"{label} vector x{args.num_envs} env-steps/s", vec, "env-steps/s")
        record(f"{label} single / Pendulum-v1", single_x, "x")
        record(f"{label} vector x{args.num_envs} / Pendulum-v1", vec_x, "x")
        print(f"Pendulum-v1 (yardstick), beside {label}: {spread([r[0] for r in runs])} steps/s")
        print(
            f"{label} single env:  {single:12,.0f} steps/s  ({single_x:.2f}x Pendulum; "
            "target >= 20,000)"
        )
        print(f"{label} single env reset: {reset * 1e6:10.1f} us")
        print(
            f"{label} vector x{args.num_envs}:  {vec:12,.0f} env-steps/s  ({vec_x:.2f}x "
            "Pendulum; target >= 100,000)"
        )
        if args.scaling and numba.config.NUMBA_NUM_THREADS > 1:  # the batch on one thread too
            threads = numba.config.NUMBA_NUM_THREADS
            segment = max(batches // 4, 5)
            timed = partial(vector_rate, venv, segment, 1)
            pairs = paired_rounds((timed, partial(on_threads, 1, timed)), 4 * args.repeats)
            ratios = [a / b for a, b in pairs]
            record(f"{label} vector x{args.num_envs} {threads} threads / one",
                   statistics.median(ratios), "x")  # fmt: skip
            print(f"{label} vector x{args.num_envs} on one thread: "
                  f"{spread([b for _, b in pairs])} env-steps/s; {threads} threads give "
                  f"{spread(ratios, '.2f', 'x')} over {len(pairs)} segments of {segment} steps "
                  "in turn")  # fmt: skip
            if model == models[0]:
                loop = machine_scaling()
                print(f"a vectorised arithmetic loop: 2 threads give {spread(loop, '.2f', 'x')} "
                      f"over {len(loop)} rounds")  # fmt: skip
    if args.bounds:  # the pipeline's parts switched off, one after the other
        for label, kw in BOUNDS.items():
            venv = make_vector(args, **kw)
            runs = paired_rounds((partial(single_rate, yardstick, args.steps, 1),
                                  partial(vector_rate, venv, batches, 1)), args.repeats)  # fmt: skip
            pendulum_runs += [r[0] for r in runs]
            vec = statistics.median(r[1] for r in runs)
            record(f"{args.env} {label} vector x{args.num_envs} env-steps/s", vec, "env-steps/s")
            print(f"{args.env} {label}, vector x{args.num_envs}: {vec:12,.0f} env-steps/s "
                  f"({statistics.median(v / p for p, v in runs):.2f}x Pendulum)")  # fmt: skip
    record("Pendulum-v1 steps/s", statistics.median(pendulum_runs), "steps/s")
    if len(rates) == 2:
        (s0, v0), (s1, v1) = rates["rk4"], rates["dopri"]
        print(f"filter_model=dopri / rk4: single {s1 / s0:.2f}x, vector {v1 / v0:.2f}x")


if __name__ == "__main__":
    run(main)
