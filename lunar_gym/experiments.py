"""The paper's studies as functions: Monte Carlo campaigns, horizon sweeps, strategy comparisons.

Every study runs policies through the env (docs/design.md: the env is the simulator) with
:func:`lunar_gym.rollout.rollout`. A policy is built in the process that runs it by a *policy
factory*: a picklable callable ``factory(env) -> policy`` (the command line passes
``functools.partial(lunar_gym.cli.make_policy, controller=..., ...)``), so this module never imports
the controllers and a campaign can run on other processes or machines.

Monte Carlo campaigns
---------------------
One episode per seed (``seed0 + i``), each from its own random initial state. Runs go to a local
process pool (``workers``) or to a ``dask.distributed`` scheduler (``scheduler``, the ``dask``
extra); each finished run is appended to ``OUT/runs.csv`` at once (flushed and synced), so a crashed
or killed campaign loses no finished run, and a rerun with the same ``OUT`` skips the seeds already
there. ``OUT/campaign.json`` records what the runs depend on beyond the seed (the env id and its
arguments resolved through the registry, the policy and the settings it was named with, the
package's version): a rerun into an ``OUT`` holding another campaign's runs fails, naming what
differs, rather than mixing them (a changed registry default counts; a controller's own default
changed within one version does not show, so start a new ``OUT`` after changing code).
``OUT/summary.json`` is written at the end. Results depend on the seed only: the same campaign on
a process pool, on Dask or serially gives the same rows (but for the timings). A campaign run in
this process or on its own process pool freezes the garbage collector's objects once the env and
the policy are made (``gc.freeze``; in this process until the campaign ends), so that the
collector's full passes, which would otherwise traverse them, do not land in the solve times
(Dask's workers are the cluster's, and left as they are).

Convergence time (:func:`convergence_days`): when the spacecraft has reached the family, the first
time from which its distance stays below ``converge_km`` for at least one revolution, as the paper's
"steady state" (0 when it starts there; NaN when it never does). Runs are reported apart by where
they start: inside 80% of the tube radius, or beyond, where the first decision may come too late.
"""

from __future__ import annotations

import csv
import gc
import json
import logging
import math
import os
import statistics
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lunar_gym.rollout import Rollout, rollout
from lunar_gym.validation import check_integer, check_output_dir

__all__ = [
    "CampaignConfig",
    "campaign_record",
    "RUN_COLUMNS",
    "TIMING_COLUMNS",
    "convergence_days",
    "read_runs",
    "run_campaign",
    "run_one",
    "sweep",
    "evaluate_policy",
    "curve_ratio",
    "ratio_interval",
    "tradeoff",
    "merge_tradeoff",
    "add_floor",
]

log = logging.getLogger(__name__)

#: The columns of ``OUT/runs.csv``: the seed, then figures of the episode's summary
#: (:func:`lunar_gym.rollout.summarize`), in the units their names say.
RUN_COLUMNS = (
    "seed", "success", "termination", "steps", "revolutions", "dv_total_mps", "dv_per_rev_mps",
    "distance_start_km", "distance_mean_km", "distance_max_km", "chi_drift_km",
    "convergence_days", "solve_ms_median", "solve_ms_p95", "solve_ms_p99", "solve_ms_max",
    "solver_failures", "est_position_rms_km", "est_velocity_rms_mps", "maneuvers",
    "phase_drift_max_days", "time_days", "perilune_epoch_drift_h", "position_deviation_max_km",
    "position_deviation_mean_km", "sigma_position_rms_km", "sigma_velocity_rms_mps", "nees_mean",
)  # fmt: skip
#: The columns added with GatewayNRHO-v1's figures: a ``runs.csv`` written before them (without
#: these columns) reads with NaN in them.
LATER_COLUMNS = RUN_COLUMNS[RUN_COLUMNS.index("time_days") :]
#: Runs that start farther from the family than this fraction of the tube radius are counted apart
#: (the first decision may not be able to keep them in).
START_FRACTION = 0.8
#: The columns that are wall-clock measurements: the only ones that differ between two runs of a
#: seed.
TIMING_COLUMNS = ("solve_ms_median", "solve_ms_p95", "solve_ms_p99", "solve_ms_max")


@dataclass(frozen=True)
class CampaignConfig:
    """What every run of a campaign shares: the env and its arguments, the policy factory."""

    env_id: str
    policy_factory: Callable
    env_kwargs: dict = field(default_factory=dict)
    converge_km: float = 20.0
    label: str = ""

    def key(self) -> str:
        """What a campaign's runs depend on beyond the seed (env, its arguments, label), as JSON."""
        return json.dumps(
            {"env": self.env_id, "kwargs": self.env_kwargs, "label": self.label}, sort_keys=True
        )


def convergence_days(r: Rollout, threshold_km: float, hold_revolutions: float = 1.0) -> float:
    """When the spacecraft has reached the family: the first time (days) from which its distance
    stays below ``threshold_km`` for at least ``hold_revolutions`` revolutions (the paper's "steady
    state": reaching the family and staying). 0 when it starts so; NaN when it never does, or when
    the episode ends before the hold is seen."""
    d = r.distance_km
    hold = max(1, int(round(hold_revolutions * r.impulses_per_rev)))
    below = d < threshold_km
    # runs of samples below the threshold: the first one of length >= hold (one more sample than
    # steps, the state at each decision and the last)
    run = 0
    for k, b in enumerate(below):
        run = run + 1 if b else 0
        if run > hold:
            return float(r.time_days[k - hold])
    return math.nan


_CACHE: dict = {}  # per process: (env, policy) by campaign key
# Whether run_one freezes the collector's objects once it has made its env and policy (in the
# campaign's own worker processes). The objects made by then (the env, the policy, the modules:
# about 140,000) live as long as the process; frozen, they are out of the collector's full
# passes, which then cost what the runs made since instead of tens of ms inside a timed solve
# (measured: one solve of 60-87 ms at the 244th run of every 500-run campaign, the collector's
# first full pass there, against at most 5-32 ms for every other run).
_FREEZE = [False]


def _campaign_worker() -> None:
    """The initializer of a campaign's process pool (its processes are the campaign's own)."""
    _FREEZE[0] = True


def run_one(seed: int, config: CampaignConfig) -> dict:
    """One episode of the campaign (in whatever process runs it): the row of ``runs.csv``."""
    import gymnasium as gym

    import lunar_gym.envs  # noqa: F401  (registers the ids in a fresh worker)

    key = config.key()
    if key not in _CACHE:
        env = gym.make(config.env_id, **config.env_kwargs)
        _CACHE[key] = (env, config.policy_factory(env))
        if _FREEZE[0]:
            gc.freeze()
    env, policy = _CACHE[key]
    r = rollout(env, policy, seed=int(seed))
    row = {"seed": int(seed), **{k: r.summary[k] for k in RUN_COLUMNS if k in r.summary}}
    row["distance_start_km"] = float(r.distance_km[0])
    row["convergence_days"] = convergence_days(r, config.converge_km)
    return {k: row[k] for k in RUN_COLUMNS}


def read_runs(path: Path) -> list[dict]:
    """The complete rows of a ``runs.csv`` (a line cut by a crash is left out: that run is redone)."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for row in rows:
        if not set(RUN_COLUMNS) - set(row) <= set(LATER_COLUMNS):
            continue
        row = {**dict.fromkeys(LATER_COLUMNS, "nan"), **row}
        if set(row) != set(RUN_COLUMNS) or any(v is None for v in row.values()):
            continue  # a line cut by a crash: that run is redone
        out.append(_parse(row))
    return out


def _parse(row: dict) -> dict:
    out = {}
    for k, v in row.items():
        if k in ("seed", "steps", "solver_failures"):
            out[k] = int(v)
        elif k == "success":
            out[k] = v == "True"
        elif k == "termination":
            out[k] = v
        else:
            out[k] = float(v)
    return out


class _RunsFile:
    """``runs.csv``, appended row by row and synced, with the header written once."""

    def __init__(self, path: Path):
        self.path = path
        new = not path.exists() or path.stat().st_size == 0
        if not new:  # drop a partial last line left by a crash
            text = path.read_text()
            if not text.endswith("\n"):
                path.write_text(text[: text.rfind("\n") + 1])
        self._f = path.open("a", newline="")
        self._w = csv.DictWriter(self._f, fieldnames=RUN_COLUMNS)
        if new:
            self._w.writeheader()
            self._sync()

    def _sync(self):
        self._f.flush()
        os.fsync(self._f.fileno())

    def add(self, row: dict):
        self._w.writerow(row)
        self._sync()

    def close(self):
        self._f.close()


def _check_scheduler(address: str, timeout_s: float):
    try:
        from dask.distributed import Client
    except ImportError as exc:  # pragma: no cover - the dask extra is part of the test extra
        raise RuntimeError(
            "--scheduler needs the dask extra: pip install 'lunar-gym[dask]'"
        ) from exc
    try:
        return Client(address, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError) as exc:
        raise ValueError(f"cannot reach the Dask scheduler at {address!r}: {exc}") from None


def run_campaign(
    config: CampaignConfig,
    runs: int,
    out: str | os.PathLike,
    seed0: int = 0,
    workers: int = 1,
    scheduler=None,
    progress: bool | None = None,
) -> dict:
    """Run (or finish) a campaign of ``runs`` episodes into the folder ``out``; returns the summary.

    ``scheduler``: a ``dask.distributed`` address (str) or ``Client``; otherwise ``workers``
    processes (1: in this process).
    """
    check_integer(runs, "runs", 1)
    check_integer(workers, "workers", 1)
    out = check_output_dir(out, "out")
    client = _check_scheduler(scheduler, 5.0) if isinstance(scheduler, str) else scheduler
    out.mkdir(parents=True, exist_ok=True)
    path = out / "runs.csv"
    done = {r["seed"]: r for r in read_runs(path)}
    _check_record(out / "campaign.json", campaign_record(config), bool(done))
    seeds = [seed0 + i for i in range(runs)]
    todo = [s for s in seeds if s not in done]
    log.info("%d of %d runs already in %s; %d to go", runs - len(todo), runs, path, len(todo))
    sink = _RunsFile(path)
    t0 = time.perf_counter()
    from tqdm.auto import tqdm

    bar = tqdm(total=runs, initial=runs - len(todo), unit="run", desc=config.env_id,
               disable=(not _isatty()) if progress is None else not progress)  # fmt: skip
    try:
        for row in _execute(config, todo, workers, client):
            done[row["seed"]] = row
            sink.add(row)
            bar.update(1)
    finally:
        sink.close()
        bar.close()
        if client is not None and client is not scheduler:
            client.close()
    rows = [done[s] for s in seeds]
    summary = summarize_campaign(config, rows, time.perf_counter() - t0)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def campaign_record(config: CampaignConfig) -> dict:
    """What a campaign's runs depend on beyond the seed, as JSON-ready data: the env id, its
    arguments (the registry's merged with the config's), the policy (a ``functools.partial``'s
    function and keywords, else its name), the label, ``converge_km`` and the package's version."""
    import gymnasium as gym

    from lunar_gym import __version__

    try:
        kwargs = {**gym.spec(config.env_id).kwargs, **config.env_kwargs}
    except gym.error.Error:
        kwargs = dict(config.env_kwargs)
    f = config.policy_factory
    policy = {"function": getattr(getattr(f, "func", f), "__qualname__", repr(f)),
              "keywords": dict(getattr(f, "keywords", {}))}  # fmt: skip
    record = {"env": config.env_id, "kwargs": kwargs, "policy": policy, "label": config.label,
              "converge_km": config.converge_km, "lunar_gym": __version__}  # fmt: skip
    return json.loads(json.dumps(record, sort_keys=True, default=repr))


def _check_record(path: Path, record: dict, resuming: bool) -> None:
    """Refuse to add runs to a folder holding another campaign's; write the record otherwise."""
    if resuming and path.exists():
        old = json.loads(path.read_text())
        differ = sorted(
            k for k in set(old) | set(record) if k != "kwargs" and old.get(k) != record.get(k)
        ) + sorted(
            f"kwargs.{k}" for k in set(old.get("kwargs", {})) | set(record["kwargs"])
            if old.get("kwargs", {}).get(k) != record["kwargs"].get(k)
        )  # fmt: skip
        if differ:
            raise ValueError(
                f"{path.parent} holds runs of another campaign (differing: {', '.join(differ)}); "
                "write to another folder, or delete it to start again"
            )
    elif resuming:
        log.warning("%s has runs but no campaign.json (made before it was recorded): resuming "
                    "without checking that they are this campaign's", path.parent)  # fmt: skip
    path.write_text(json.dumps(record, indent=1, sort_keys=True))


def _isatty() -> bool:
    import sys

    return sys.stderr.isatty()


def _execute(config, seeds, workers, scheduler):
    """Yield rows as runs finish."""
    if not seeds:
        return
    if scheduler is not None:  # a dask.distributed Client
        from dask.distributed import as_completed as dask_completed

        futures = scheduler.map(run_one, seeds, config=config, pure=False)
        for fut in dask_completed(futures):
            yield fut.result()
        return
    if workers == 1:  # in this process: frozen for the campaign only (see _FREEZE), unless the
        # caller had frozen objects of its own (then what the campaign froze stays frozen too)
        frozen_before = gc.get_freeze_count() > 0
        try:
            for k, s in enumerate(seeds):
                row = run_one(s, config)
                if k == 0:
                    gc.freeze()
                yield row
        finally:
            if not frozen_before:
                gc.unfreeze()
        return
    import multiprocessing as mp

    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"),
                             initializer=_campaign_worker) as pool:  # fmt: skip
        futures = [pool.submit(run_one, s, config) for s in seeds]
        for fut in as_completed(futures):
            yield fut.result()


def summarize_campaign(config: CampaignConfig, rows: list[dict], wall_s: float) -> dict:
    """The campaign's figures (see ``lunar-gym montecarlo``).

    Runs are split by where they start: inside :data:`START_FRACTION` of the tube radius or beyond
    it (the env's ``tube_radius_km``, 100 km unless the campaign's env arguments say otherwise),
    with a success rate each. Convergence (:func:`convergence_days`) is reported as a distribution
    over the successful runs: median, 90th percentile, largest, and how many never converged.
    The success rate, the dV per revolution (every run's dV over every run's revolutions) and the
    mean distance (over runs of each run's mean) carry 95% bootstrap intervals over the runs
    (``*_ci95``, :mod:`lunar_gym.intervals`), as :func:`evaluate_policy`'s rows do.
    """
    tube = float(config.env_kwargs.get("tube_radius_km", 100.0))
    inside = [r for r in rows if r["distance_start_km"] <= START_FRACTION * tube]
    beyond = [r for r in rows if r["distance_start_km"] > START_FRACTION * tube]
    ok = [r for r in rows if r["success"]]
    dv = [r["dv_total_mps"] for r in ok]
    conv = [r["convergence_days"] for r in ok if math.isfinite(r["convergence_days"])]
    solve = [r["solve_ms_median"] for r in rows]
    revs = sum(r["revolutions"] for r in rows)

    def pct(v, q):
        return float(np.percentile(v, q)) if v else math.nan

    def rate(group):  # None for no runs (NaN would not compare equal to itself)
        return sum(r["success"] for r in group) / len(group) if group else None

    return {
        "env": config.env_id,
        "label": config.label,
        "env_kwargs": config.env_kwargs,
        "runs": len(rows),
        "revolutions": float(statistics.median(r["revolutions"] for r in rows)),
        "success_rate": len(ok) / len(rows),
        "dv_per_rev_mps": sum(r["dv_total_mps"] for r in rows) / revs,
        "distance_mean_km": float(np.mean([r["distance_mean_km"] for r in rows])),
        **_intervals(rows),
        "start_fraction": START_FRACTION,
        "runs_starting_inside": len(inside),
        "success_rate_starting_inside": rate(inside),
        "runs_starting_beyond": len(beyond),
        "success_rate_starting_beyond": rate(beyond),
        "distance_start_km_median": pct([r["distance_start_km"] for r in rows], 50),
        "dv_total_mps_median": pct(dv, 50),
        "dv_total_mps_p95": pct(dv, 95),
        "convergence_km": config.converge_km,
        "convergence_days_median": pct(conv, 50),
        "convergence_days_p90": pct(conv, 90),
        "convergence_days_max": max(conv) if conv else math.nan,
        "converged_runs": len(conv),
        "never_converged_runs": len(ok) - len(conv),
        "solve_ms_median": pct(solve, 50),
        "solve_ms_p99": pct([r["solve_ms_p99"] for r in rows], 50),
        "solve_ms_max": max(r["solve_ms_max"] for r in rows),
        "solver_failures": int(sum(r["solver_failures"] for r in rows)),
        "wall_s": wall_s,
    }


def sweep(env_id: str, factory_for: Callable, nps, ncs, revolutions: float, seed: int = 0,
          env_kwargs: dict | None = None) -> list[dict]:  # fmt: skip
    """One episode per (Np, Nc) with Nc <= Np: the average ``|dV|`` per impulse (m/s) and the average
    compute time per impulse (ms). ``factory_for(np_, nc)`` gives the policy factory."""
    import gymnasium as gym

    env = gym.make(env_id, revolutions=revolutions, **(env_kwargs or {}))
    rows = []
    for n_p in nps:
        for n_c in ncs:
            if n_c > n_p:
                continue
            r = rollout(env, factory_for(n_p, n_c)(env), seed=seed)
            rows.append({
                "np": n_p, "nc": n_c, "dv_per_impulse_mps": float(np.mean(r.dv_mps)),
                "solve_ms_mean": float(np.mean(r.solve_ms)), "success": r.success,
                "dv_total_mps": r.summary["dv_total_mps"], "steps": r.summary["steps"],
            })  # fmt: skip
            log.info("Np %d Nc %d: %s", n_p, n_c, rows[-1])
    return rows


def evaluate_policy(env, policy, seeds, label: str = "") -> tuple[dict, list[Rollout]]:
    """One episode of ``policy`` per seed in ``env``: the row ``lunar-gym evaluate`` reports, and
    the episodes.

    The row: ``policy`` (``label``), ``episodes``, ``success_rate`` (in the tube to the end),
    ``dv_per_rev_mps`` (total dV over total revolutions flown), ``distance_mean_km`` (mean over
    episodes of their mean distance), ``distance_max_km``, ``episode_steps_mean``, ``return_mean``,
    ``compute_ms_per_action`` (median of ``predict`` at the call site), ``revolutions_mean``, and
    95% bootstrap intervals over the episodes of the first three figures,
    ``success_rate_ci95``, ``dv_per_rev_mps_ci95`` and ``distance_mean_km_ci95`` (``[low, high]``:
    :mod:`lunar_gym.intervals`).
    """
    runs = [rollout(env, policy, seed=int(s)) for s in seeds]
    if not runs:
        raise ValueError("seeds must hold at least one seed")
    revs = sum(r.summary["revolutions"] for r in runs)
    row = {
        "policy": label, "episodes": len(runs),
        "success_rate": sum(r.success for r in runs) / len(runs),
        "dv_per_rev_mps": sum(r.summary["dv_total_mps"] for r in runs) / revs,
        "distance_mean_km": float(np.mean([r.summary["distance_mean_km"] for r in runs])),
        "distance_max_km": float(max(r.summary["distance_max_km"] for r in runs)),
        "episode_steps_mean": float(np.mean([r.summary["steps"] for r in runs])),
        "return_mean": float(np.mean([r.summary["return"] for r in runs])),
        "compute_ms_per_action": float(np.median(np.concatenate([r.solve_ms for r in runs]))),
        "revolutions_mean": revs / len(runs),
    }  # fmt: skip
    row.update(_intervals([r.summary for r in runs]))
    return row, runs


def _intervals(episodes: list[dict]) -> dict:
    """The 95% bootstrap intervals (:func:`lunar_gym.intervals.episode_intervals`) of the dV per
    revolution, the mean distance and the success rate over ``episodes`` (each with
    ``dv_total_mps``, ``revolutions``, ``distance_mean_km`` and ``success``)."""
    from lunar_gym.intervals import episode_intervals

    return episode_intervals(*([e[k] for e in episodes] for k in
                               ("dv_total_mps", "revolutions", "distance_mean_km", "success")))  # fmt: skip


def curve_ratio(curve, distance_km: float, dv: float) -> float:
    """``dv`` over the curve's dV at ``distance_km``: the curve (rows with ``distance_mean_km`` and
    ``dv_per_rev_mps``, e.g. an NMPC with its impulse weight swept) interpolated linearly in
    distance; NaN outside the curve's range of distances (no extrapolation)."""
    pts = sorted((r["distance_mean_km"], r["dv_per_rev_mps"]) for r in curve)
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    if not xs or not xs[0] <= distance_km <= xs[-1]:
        return math.nan
    return dv / float(np.interp(distance_km, xs, ys))


def tradeoff(env, curves: dict, policies: dict, seeds, knobs: dict | None = None) -> dict:
    """dV against tracking accuracy on the same seeds: every policy of every curve (e.g. an NMPC
    strategy with its impulse weight R swept: {strategy: {R: policy}}) and every other policy
    (``policies``: {label: policy}), each row of :func:`evaluate_policy` with, for the policies,
    the ratio of their dV to each curve's at their own mean distance (``ratio_to_<curve>``) and
    its 95% bootstrap interval over the seeds (``ratio_to_<curve>_ci95``, :func:`ratio_interval`),
    and for each curve's points the ratio (no interval) against the other curves.

    ``knobs`` names, per curve, the key its swept value is stored under in its rows (``"r"``
    unless given, the NMPC's impulse weight; e.g. ``{"floquet": "deadband_mps"}``).

    Returns {"curves": {name: [rows with the knob]}, "policies": [rows]}.
    """
    knobs = knobs or {}
    out = {"curves": {}, "policies": []}
    flown = {}  # the episodes of each curve's rows, for the ratios' intervals
    for name, by_r in curves.items():
        key = knobs.get(name, "r")
        rows = []
        for r, policy in by_r.items():
            label = f"{name} R={r:g}" if key == "r" else f"{name} {key}={r:g}"
            row, flown[name, r] = evaluate_policy(env, policy, seeds, label)
            rows.append({**row, key: r} if key == "r" else {**row, "knob": key, key: r})
            log.info("%s", rows[-1])
        out["curves"][name] = rows
    runs_of = {}
    for label, policy in policies.items():
        row, runs_of[label] = evaluate_policy(env, policy, seeds, label)
        out["policies"].append(row)
    out = _ratios(out)
    for row in out["policies"]:
        for name, rows in out["curves"].items():
            key = knobs.get(name, "r")
            ok = [flown[name, c[key]] for c in rows if c["success_rate"] == 1.0]
            row[f"ratio_to_{name}_ci95"] = ratio_interval(ok, runs_of[row["policy"]])
    return out


def _ratios(result: dict) -> dict:
    """The ``ratio_to_<curve>`` entries of a :func:`tradeoff` result, made afresh: every policy
    against every curve, every curve's point against the other curves (the points of a curve
    that kept every episode in the tube, no extrapolation)."""
    full = {name: [c for c in rows if c["success_rate"] == 1.0]
            for name, rows in result["curves"].items()}  # fmt: skip
    rows = [(None, r) for r in result["policies"]]
    rows += [(name, r) for name, pts in result["curves"].items() for r in pts]
    for own, row in rows:
        for name, ok in full.items():
            if name != own:
                row[f"ratio_to_{name}"] = curve_ratio(
                    ok, row["distance_mean_km"], row["dv_per_rev_mps"]
                )
    return result


def merge_tradeoff(result: dict, other: dict, suffix: str = "") -> dict:
    """``result`` with the curves and policies of ``other`` (another :func:`tradeoff` result on the
    same env and seeds, e.g. with the navigation off: names get ``suffix``), the ratios made
    afresh. A ValueError when the env or the seeds differ."""
    for key in ("env", "seeds"):
        if key in result and key in other and result[key] != other[key]:
            raise ValueError(f"tradeoff results differ in {key}: {result[key]} and {other[key]}")
    out = {**result, "curves": dict(result["curves"]), "policies": list(result["policies"])}
    for name, rows in other["curves"].items():
        out["curves"][name + suffix] = [dict(r) for r in rows]
    for r in other["policies"]:
        out["policies"].append({**r, "policy": r["policy"] + suffix})
    return _ratios(out)


def add_floor(result: dict, floor: dict) -> dict:
    """``result`` with the fuel floor (:func:`lunar_gym.floor.fuel_floor`, its ``start_mean``):
    ``result["floor"]`` holds each version's dV per revolution, and every row its ratio to each
    (``ratio_to_floor_<version>``)."""
    levels = {v: floor["start_mean"][v]["dv_per_rev_mps"] for v in floor["versions"]}
    out = {**result, "floor": {"dv_per_rev_mps": levels, "chi_km": floor["start_mean"]["chi_km"]}}
    rows = list(out["policies"]) + [r for pts in out["curves"].values() for r in pts]
    for row in rows:
        for v, level in levels.items():
            row[f"ratio_to_floor_{v}"] = row["dv_per_rev_mps"] / level if level > 0 else math.nan
    return out


def ratio_interval(curve_episodes: list, episodes: list) -> list[float]:
    """The 95% bootstrap interval of :func:`curve_ratio` over the seeds: the policy's episodes
    (``episodes``, rollouts) and every curve point's (``curve_episodes``, one list of rollouts per
    point, on the same seeds) resampled together, seed by seed, the curve re-interpolated in each
    resample (:mod:`lunar_gym.intervals`). ``[nan, nan]`` when the ratio is undefined in some
    resamples (the policy's mean distance outside the curve's range there), or for no points."""
    from lunar_gym.intervals import bootstrap_interval

    if not curve_episodes:
        return [math.nan, math.nan]
    keys = ("dv_total_mps", "revolutions", "distance_mean_km")
    arrays = tuple(np.array([r.summary[k] for r in runs], dtype=np.float64)
                   for runs in (episodes, *curve_episodes) for k in keys)  # fmt: skip

    def ratio(*a, axis=-1):
        def figures(i):  # dV per revolution and mean distance of point i (0: the policy)
            dv, revs, dist = a[3 * i], a[3 * i + 1], a[3 * i + 2]
            return dv.sum(axis) / revs.sum(axis), dist.mean(axis)

        (dv_p, dist_p), curve = figures(0), [figures(i) for i in range(1, len(a) // 3)]
        dv_p, dist_p = np.atleast_1d(dv_p), np.atleast_1d(dist_p)
        out = [curve_ratio([{"distance_mean_km": np.atleast_1d(d)[b], "dv_per_rev_mps":
                             np.atleast_1d(v)[b]} for v, d in curve], dist_p[b], dv_p[b])
               for b in range(dv_p.size)]  # fmt: skip
        return np.asarray(out).reshape(np.shape(a[0].sum(axis)))

    return bootstrap_interval(arrays, ratio)
