"""The learned policies of issue 30 (docs/results/learned.md): what the runs were, and their tables.

    python docs/figures/learned.py collect RUNS_DIR --out learned_runs.json   # make.sh learned_floquet
    python docs/figures/learned.py runs learned_runs.json --env L2Halo         # the runs' folders
    python docs/figures/learned.py tables                                     # the results page's tables

``collect`` keeps, for every training run of the stage (its folder's ``run.json`` and
``evaluations.csv``), how it was trained and what it reached: the budget asked (minutes), the env
steps and wall time reached, the learning curve. ``tables`` joins them with the held-out
evaluations (``learned_floquet_*.json``: 20 episodes, seeds 1000-1019, with each policy's ratio to
the NMPC's curve, to Floquet-mode control's curve and to the floor, made by ``lunar-gym
tradeoff``). Nothing here measures.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import statistics
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: Run folder name -> (method, budget in minutes): resfq = residual on Floquet-mode control with
#: its coordinates, resfs = the same with 4 frames, resf = without the coordinates.
PATTERN = re.compile(r"^(resfq|resfs|resf)(30)?_(\w+?)_s(\d+)$")
METHODS = {
    "resfq": "residual on Floquet, its coordinates, memoryless",
    "resfs": "residual on Floquet, its coordinates, 4 frames",
    "resf": "residual on Floquet, no coordinates, memoryless",
}
ENVS = ("L2Halo", "L2NRHO", "L1Lyapunov")


def collect(runs_dir: Path, out: Path) -> None:
    rows = []
    for folder in sorted(Path(runs_dir).iterdir()):
        m = PATTERN.match(folder.name)
        if not m or not (folder / "run.json").exists():
            continue
        run = json.loads((folder / "run.json").read_text())
        with (folder / "evaluations.csv").open(newline="") as f:
            curve = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
        rows.append({
            "run": folder.name, "method": m.group(1), "env": m.group(3),
            "budget_minutes": 30 if m.group(2) else 10, "seed": run["seed"],
            "algo": run["algo"], "residual": run["residual"],
            "observation": run.get("observation"), "env_kwargs": run["env_kwargs"],
            "steps": run["steps"], "wall_s": run["wall_s"], "curve": curve,
        })  # fmt: skip
    out.write_text(json.dumps(rows, indent=1) + "\n")


def _evaluations() -> dict:
    """run name -> its held-out row (with ratios), over the envs' learned_floquet_*.json."""
    out = {}
    for e in ENVS:
        p = HERE / f"learned_floquet_{e}.json"
        if not p.exists():
            continue
        d = json.loads(p.read_text())
        for r in d["policies"]:
            name = Path(r["policy"]).parent.name if r["policy"].endswith(".npz") else r["policy"]
            out[(e, name)] = r
    return out


def _r(row, key):
    v = row.get(key)
    return "-" if v is None or not math.isfinite(v) else f"{v:.2f}"


def _row(r):
    ok = round(r["success_rate"] * r["episodes"])
    return (f"{ok}/{r['episodes']} | {r['dv_per_rev_mps']:.3f} | {r['distance_mean_km']:.1f} / "
            f"{r['distance_max_km']:.1f} | {_r(r, 'ratio_to_fixed_chi')} | "
            f"{_r(r, 'ratio_to_floquet')} | {_r(r, 'ratio_to_floor_grid')} | "
            f"{_r(r, 'ratio_to_floor_navigation')}")  # fmt: skip


def training_table(runs, evals) -> None:
    print("| env | method | seed | budget (min) | steps reached | wall (min) | in the tube | dV per "
          "rev (m/s) | mean / max distance (km) | / NMPC curve | / Floquet curve | / grid floor | "
          "/ navigation floor |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in runs:
        ev = evals.get((r["env"], r["run"]))
        cells = _row(ev) if ev else "(not evaluated) | | | | | | "
        print(f"| {r['env']}-v0 | {METHODS[r['method']]} | {r['seed']} | {r['budget_minutes']} | "
              f"{r['steps']:,} | {r['wall_s'] / 60:.1f} | {cells} |")  # fmt: skip


def references_table(evals) -> None:
    print("| env | policy | in the tube | dV per rev (m/s) | mean / max distance (km) | / NMPC curve "
          "| / Floquet curve | / grid floor | / navigation floor |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for (e, name), r in evals.items():
        if not PATTERN.match(name):
            print(f"| {e}-v0 | `{name}` | {_row(r)} |")


def memory_table(runs, evals) -> None:
    """Memory (4 frames) against none, same env, seeds and budget: each seed's pair and the mean
    over the seeds both have."""
    print("| env | budget (min) | seeds | memoryless: in the tube, dV/rev @ mean km, / NMPC | 4 "
          "frames: the same | frames / memoryless dV | difference in mean distance (km) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    keyed = {(r["env"], r["budget_minutes"], r["method"], r["seed"]): r for r in runs}
    groups = sorted({(r["env"], r["budget_minutes"]) for r in runs})
    for env, budget in groups:
        pairs = []
        for (e, b, m, s), r in keyed.items():
            other = keyed.get((e, b, "resfs", s))
            if (e, b) == (env, budget) and m == "resfq" and other:
                a, f = evals.get((e, r["run"])), evals.get((e, other["run"]))
                if a and f:
                    pairs.append((s, a, f))
        if not pairs:
            continue

        def cell(x):
            ok = round(x["success_rate"] * x["episodes"])
            return (f"{ok}/{x['episodes']}, {x['dv_per_rev_mps']:.3f} @ "
                    f"{x['distance_mean_km']:.1f}, {_r(x, 'ratio_to_fixed_chi')}")  # fmt: skip

        for s, a, f in sorted(pairs, key=lambda p: p[0]):
            print(f"| {env}-v0 | {budget} | {s} | {cell(a)} | {cell(f)} | "
                  f"{f['dv_per_rev_mps'] / a['dv_per_rev_mps']:.3f} | "
                  f"{f['distance_mean_km'] - a['distance_mean_km']:+.1f} |")  # fmt: skip
        if len(pairs) > 1:
            ratio = statistics.mean(f["dv_per_rev_mps"] / a["dv_per_rev_mps"] for _, a, f in pairs)
            dd = statistics.mean(f["distance_mean_km"] - a["distance_mean_km"] for _, a, f in pairs)
            print(f"| {env}-v0 | {budget} | mean of {len(pairs)} | | | **{ratio:.3f}** | "
                  f"{dd:+.1f} |")  # fmt: skip


def tables() -> None:
    p = HERE / "learned_runs.json"
    runs = json.loads(p.read_text()) if p.exists() else []
    evals = _evaluations()
    print("## training runs (held-out seeds 1000-1019)\n")
    training_table(runs, evals)
    print("\n## references on the same seeds\n")
    references_table(evals)
    print("\n## memory against none\n")
    memory_table(runs, evals)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect")
    c.add_argument("runs_dir", type=Path)
    c.add_argument("--out", type=Path, required=True)
    r = sub.add_parser("runs")
    r.add_argument("data", type=Path)
    r.add_argument("--env", required=True)
    sub.add_parser("tables")
    args = ap.parse_args(argv)
    if args.cmd == "collect":
        collect(args.runs_dir, args.out)
    elif args.cmd == "runs":
        for row in json.loads(args.data.read_text()):
            if row["env"] == args.env:
                print(row["run"])
    else:
        tables()
    return 0


if __name__ == "__main__":
    sys.exit(main())
