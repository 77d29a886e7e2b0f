"""The result tables of the docs' results pages (docs/results/), printed as Markdown from the data
files in this folder.

    python docs/figures/tables.py [NAME ...]      # every table of TABLES when none is named
    python docs/figures/tables.py fuel:fuel_paper_biased.json    # a table of another data file

Each table is a view of one data file written by a command of ``make.sh``; nothing here measures.
"""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
STRATEGIES = ["fixed_chi", "variable_chi", "fixed_orbit", "reference_trajectory"]


def _load(name):
    return json.loads((HERE / name).read_text())


def _cell(row):
    if row is None:
        return "-"
    ok = f"{row['successes']}/{row['seeds']}"
    return f"{row['dv_total_mps']:.2f} @ {row['distance_mean_km']:.1f} km ({ok})"


def fuel(name="fuel_paper.json"):
    rows = _load(name)
    by = {(r["env"], r["basis"], r["strategy"]): r for r in rows}
    envs = list(dict.fromkeys(r["env"] for r in rows))
    bases = list(dict.fromkeys(r["basis"] for r in rows))
    print(
        "| env | "
        + " | ".join(STRATEGIES)
        + " | fixed_chi / reference |"
        + (" fixed_chi, paper basis | paper basis: fixed / reference |" if "paper" in bases else "")
    )
    print("|---" * (6 + 2 * ("paper" in bases)) + "|")
    for e in envs:
        cells = [_cell(by.get((e, "default", s))) for s in STRATEGIES]
        f, ref = by.get((e, "default", "fixed_chi")), by.get((e, "default", "reference_trajectory"))
        line = (
            f"| {e} | " + " | ".join(cells) + f" | {f['dv_total_mps'] / ref['dv_total_mps']:.2f} |"
        )
        if "paper" in bases:
            fp, rp = by[(e, "paper", "fixed_chi")], by[(e, "paper", "reference_trajectory")]
            line += f" {_cell(fp)} | {fp['dv_total_mps'] / rp['dv_total_mps']:.2f} |"
        print(line)


def presets():
    rows = _load("presets.json")
    names = list(dict.fromkeys(r["preset"] for r in rows))
    by = {(r["env"], r["preset"]): r for r in rows}
    print("| env | " + " | ".join(f"`{n}`" for n in names) + " |")
    print("|---" * (1 + len(names)) + "|")
    for e in dict.fromkeys(r["env"] for r in rows):
        cells = []
        for n in names:
            r = by[(e, n)]
            cells.append(
                f"{r['successes']}/{r['seeds']}, {r['dv_per_rev_mps']:.3f} m/s/rev, "
                f"{r['distance_mean_km']:.1f} km"
            )
        print(f"| {e} | " + " | ".join(cells) + " |")


MONTECARLO = (("montecarlo_L2Halo_summary.json", "default (1 km, 1 cm/s insertion error)", "RTI"),
              ("montecarlo_L2Halo_far_summary.json", "poor (30 km, 0.1 m/s)", "RTI"),
              ("montecarlo_L2Halo_far_gn_summary.json", "poor", "full Gauss-Newton"),
              ("montecarlo_L2Halo_far_split_summary.json", "poor", "split RTI"))  # fmt: skip


def montecarlo():
    """The Monte Carlo campaigns on L2Halo-v0 (montecarlo_L2Halo*_summary.json): one row per
    campaign, the solve times the median run's median and 99th percentile and the largest."""
    print("| start | solver | runs in the tube | of those starting inside / beyond 80% of the tube "
          "| total dV median / p95 (m/s) | convergence median / p90 / largest (days) | never "
          "converged | solve median / p99 / largest (ms) | wall (s) |")  # fmt: skip
    print("|---" * 9 + "|")
    for name, start, solver in MONTECARLO:
        if not (HERE / name).exists():
            continue
        s = _load(name)
        inside = round(s["runs_starting_inside"] * s["success_rate_starting_inside"])
        n_beyond = s.get("runs_starting_beyond", 0)
        beyond = round(n_beyond * (s.get("success_rate_starting_beyond") or 0.0))
        print(f"| {start} | {solver} | {round(s['runs'] * s['success_rate'])} of {s['runs']} | "
              f"{inside} of {s['runs_starting_inside']} / {beyond} of {n_beyond} | "
              f"{s['dv_total_mps_median']:.2f} / {s['dv_total_mps_p95']:.2f} | "
              f"{s['convergence_days_median']:.2f} / {s['convergence_days_p90']:.1f} / "
              f"{s['convergence_days_max']:.1f} | {s['never_converged_runs']} | "
              f"{s['solve_ms_median']:.2f} / {s['solve_ms_p99']:.2f} / {s['solve_ms_max']:.1f} | "
              f"{s['wall_s']:.0f} |")  # fmt: skip


def compare():
    print("| case | " + " | ".join(STRATEGIES) + " | fixed_chi / reference |")
    print("|---" * 6 + "|")
    for path in sorted(HERE.glob("compare_*.csv")):
        rows = {r["strategy"]: r for r in csv.DictReader(path.open())}
        cells = []
        for s in STRATEGIES:
            r = rows[s]
            ok = "" if r["success"] == "True" else ", leaves the tube"
            cells.append(
                f"{float(r['dv_total_mps']):.1f} m/s @ {float(r['distance_mean_km']):.1f} km{ok}"
            )
        ratio = float(rows["fixed_chi"]["dv_total_mps"]) / float(
            rows["reference_trajectory"]["dv_total_mps"]
        )
        print(f"| {path.stem[8:]} | " + " | ".join(cells) + f" | {ratio:.2f} |")


SWEEP_ENVS = ("L1Lyapunov", "L2Lyapunov", "L1Halo", "L2Halo", "L1NRHO", "L2NRHO")


def sweeps():
    """The horizon sweeps (sweep_*.csv): per family the least and largest dV per impulse over
    the (Np, Nc) pairs that stayed in the tube, the mean over Np by Nc (the largest in bold),
    the range of the mean solve time, and a least-squares plane of solve time in Np and Nc (its
    slopes and R^2)."""
    print("| family | pairs in the tube | least dV per impulse (Np, Nc) | largest (Np, Nc) | mean dV "
          "per impulse by Nc = 1 / 2 / ... (mm/s) | solve ms, range | ms per unit of Np / Nc "
          "(least squares, R^2) |")  # fmt: skip
    print("|---" * 7 + "|")
    for e in SWEEP_ENVS:
        path = HERE / f"sweep_{e}.csv"
        if not path.exists():
            continue
        with path.open() as f:
            every = list(csv.DictReader(f))
        rows = [r for r in every if r["success"] == "True"]

        def dv(r):
            return 1000.0 * float(r["dv_per_impulse_mps"])

        lo, hi = min(rows, key=dv), max(rows, key=dv)
        by_nc = {}
        for r in rows:
            by_nc.setdefault(int(r["nc"]), []).append(dv(r))
        means = {k: sum(v) / len(v) for k, v in sorted(by_nc.items())}
        peak = max(means, key=means.get)
        cells = " / ".join(f"**{m:.1f}**" if k == peak else f"{m:.1f}" for k, m in means.items())
        t = [float(r["solve_ms_mean"]) for r in rows]
        slope_np, slope_nc, r2 = _plane([int(r["np"]) for r in rows],
                                        [int(r["nc"]) for r in rows], t)  # fmt: skip
        print(f"| {e} | {len(rows)} of {len(every)} | {dv(lo):.1f} ({lo['np']}, {lo['nc']}) | "
              f"{dv(hi):.1f} ({hi['np']}, {hi['nc']}) | {cells} | {min(t):.2f}-{max(t):.2f} | "
              f"{slope_np:.2f} / {slope_nc:.2f} ({r2:.2f}) |")  # fmt: skip


def _plane(x, y, z):
    """The least-squares plane z = a + b x + c y: (b, c, R^2)."""
    import numpy as np

    a = np.column_stack([np.ones(len(x)), x, y])
    z = np.asarray(z, dtype=float)
    coef, *_ = np.linalg.lstsq(a, z, rcond=None)
    r2 = 1.0 - float(np.sum((z - a @ coef) ** 2) / np.sum((z - z.mean()) ** 2))
    return float(coef[1]), float(coef[2]), r2


def families():
    """The family models' held-out errors (lunar_gym/data/manifest.json, written by
    ``lunar-gym families build``): every other member kept out of the fit, both bases."""
    manifest = json.loads((HERE.parents[1] / "lunar_gym" / "data" / "manifest.json").read_text())
    print("| family | members | chi range (km) | default basis (orders; pieces) | max / RMS km | "
          "max mm/s | paper basis (N; pieces) | max / RMS km | max mm/s |")  # fmt: skip
    print("|---" * 9 + "|")
    for name, f in sorted(manifest["families"].items()):
        cells = []
        for basis in ("default", "paper"):
            fit = f["fit"][basis]
            if fit["basis"] == "tensor":
                orders = "tensor K {}, M {}".format(*fit["orders"])
            else:
                orders = " ".join(f"N {o}" for o in fit["orders"])
            cells.append(f"{orders}; {fit['pieces']} | {fit['max_position_km']:.3g} / "
                         f"{fit['rms_position_km']:.3g} | {1000 * fit['max_velocity_mps']:.3g}")  # fmt: skip
        lo, hi = f["chi_range_km"]
        print(f"| `{name}` | {f['members']} | {lo:,.0f} - {hi:,.0f} | " + " | ".join(cells) + " |")


def filter_model():
    """The NMPC with the EKF on L2NRHO-v0 with the filter's two prediction models (RK4 substeps,
    the default, or the truth's Dormand-Prince pair), 20 runs x 10 revolutions on the same seeds
    (filter_model_L2NRHO_*_runs.csv): medians over the runs."""
    import statistics

    print("| filter model | runs in the tube | dV median (m/s) | mean distance median (km) | "
          "estimate's position / velocity error RMS median (km, m/s) |")  # fmt: skip
    print("|---|---|---|---|---|")
    for model in ("rk4", "dopri"):
        with (HERE / f"filter_model_L2NRHO_{model}_runs.csv").open() as f:
            rows = list(csv.DictReader(f))

        def med(key, rows=rows):
            return statistics.median(float(r[key]) for r in rows)

        ok = sum(r["success"] == "True" for r in rows)
        print(f"| `{model}` | {ok}/{len(rows)} | {med('dv_total_mps'):.2f} | "
              f"{med('distance_mean_km'):.2f} | {med('est_position_rms_km'):.2f}, "
              f"{med('est_velocity_rms_mps'):.3f} |")  # fmt: skip


def xac():
    """x-axis-crossing control (the crossings fit, ``xac_fit``) against the NMPC's R curve on
    L2NRHO-v0 under SRP (xac_L2NRHO_srp.json), 20 held-out seeds of 10 revolutions."""
    d = _load("xac_L2NRHO_srp.json")
    print("| policy | in the tube | dV per rev (m/s) | mean / max distance (km) |")
    print("|---|---|---|---|")
    for r in d["curves"]["fixed_chi"] + d["policies"]:
        name = (
            f"NMPC fixed_chi, R {r['r']:g}" if "r" in r else "x-axis-crossing control (`xac_fit`)"
        )
        print(f"| {name} | {round(r['success_rate'] * r['episodes'])}/{r['episodes']} | "
              f"{r['dv_per_rev_mps']:.3f} | {r['distance_mean_km']:.1f} / "
              f"{r['distance_max_km']:.1f} |")  # fmt: skip


def nav():
    """The NMPC with the EKF in the loop, 10 revolutions of L2Halo-v0 (nav_L2Halo.json)."""
    s = _load("nav_L2Halo.json")
    print("| dV (m/s) | mean / max distance (km) | estimation error RMS: position (km), velocity "
          "(m/s) | solve median / largest (ms) | chosen chi's drift (km) | in the tube |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    print(f"| {s['dv_total_mps']:.2f} | {s['distance_mean_km']:.1f} / {s['distance_max_km']:.1f} "
          f"| {s['est_position_rms_km']:.2f}, {s['est_velocity_rms_mps']:.3f} | "
          f"{s['solve_ms_median']:.2f} / {s['solve_ms_max']:.1f} | {s['chi_drift_km']:.0f} | "
          f"{s['success']} |")  # fmt: skip


def chi():
    d = _load("chi_anchor_L2Halo.json")
    print(
        "| chi_weight (1/km^2) | chosen chi's largest / final drift (median km) | dV per rev "
        "(m/s) | mean distance (km) | in the tube |"
    )
    print("|---|---|---|---|---|")
    for r in d["rows"]:
        print(
            f"| {r['chi_weight']:g} | {r['drift_max_km_median']:.0f} / "
            f"{r['drift_final_km_median']:.0f} | {r['dv_per_rev_mps']:.3f} | "
            f"{r['distance_mean_km']:.1f} | {r['successes']}/{r['seeds']} |"
        )


def _curve_at(curve, d):
    pts = sorted(
        (c["distance_mean_km"], c["dv_per_rev_mps"]) for c in curve if c["success_rate"] == 1.0
    )
    if not pts or not pts[0][0] <= d <= pts[-1][0]:
        return math.nan
    for (x0, y0), (x1, y1) in zip(pts, pts[1:], strict=False):
        if x0 <= d <= x1:
            return y0 + (y1 - y0) * (d - x0) / (x1 - x0) if x1 > x0 else y0
    return pts[-1][1]


def strategies(name="strategies_L2Halo.json"):
    d = _load(name)
    curves = d["curves"]
    print(
        "| strategy | R | dV per rev (m/s) | mean distance (km) | in the tube | fixed_chi's dV at "
        "that distance | ratio |"
    )
    print("|---|---|---|---|---|---|---|")
    for s, rows in curves.items():
        for r in rows:
            at = _curve_at(curves["fixed_chi"], r["distance_mean_km"])
            print(
                f"| {s} | {r['r']:g} | {r['dv_per_rev_mps']:.3f} | {r['distance_mean_km']:.1f} | "
                f"{100 * r['success_rate']:.0f}% | {at:.3f} | {at / r['dv_per_rev_mps']:.2f} |"
            )


def rti(full="fuel_paper_gn.json", name="fuel_paper.json"):
    """The real-time iteration (the default solver) against the full Gauss-Newton solve, same
    seeds."""
    rows = {(r["env"], r["strategy"]): r for r in _load(name) if r["basis"] == "default"}
    print("| env | strategy | full solve: dV @ mean distance | RTI | RTI / full dV |")
    print("|---|---|---|---|---|")
    for b in _load(full):
        r = rows[(b["env"], b["strategy"])]
        print(f"| {r['env']} | {r['strategy']} | {_cell(b)} | {_cell(r)} | "
              f"{r['dv_total_mps'] / b['dv_total_mps']:.4f} |")  # fmt: skip


def rti_split():
    """The split real-time iteration (preparation and feedback phases) against the full
    Gauss-Newton solve, same seeds."""
    rti(name="fuel_paper_rti_split.json")


def learned():
    """The learned comparators against the NMPC's R curve (tradeoff_*.json), 20 held-out
    episodes per point: the curve's points, then each policy with its dV over the curve's at its
    own mean distance (between the curve's points that kept every episode in the tube)."""
    for e in ("L2Halo", "L2NRHO", "L1Lyapunov"):
        p = HERE / f"tradeoff_{e}.json"
        if not p.exists():
            continue
        d = json.loads(p.read_text())
        print(f"\n**{e}-v0**\n")
        print(
            "| policy | in the tube | dV per rev (m/s) | mean / max distance (km) | ratio to the "
            "NMPC curve | compute per action (ms) |"
        )
        print("|---|---|---|---|---|---|")
        rows = [{**c, "policy": f"NMPC fixed_chi, R {c['r']:g}"} for c in d["curves"]["fixed_chi"]]
        for r in rows + d["policies"]:
            ratio = r.get("ratio_to_fixed_chi", math.nan)
            print(
                f"| {r['policy']} | {100 * r['success_rate']:.0f}% | {r['dv_per_rev_mps']:.3f} | "
                f"{r['distance_mean_km']:.1f} / {r['distance_max_km']:.1f} | "
                f"{'-' if 'r' in r or not math.isfinite(ratio) else f'{ratio:.2f}'} | "
                f"{r['compute_ms_per_action']:.3f} |"
            )


def gateway(period_days=6.5233, prefix="gateway",
            cases=("baseline", "xac", "baseline_exact", "xac_exact", "baseline_srp10",
                   "xac_srp10")):  # fmt: skip
    """GatewayNRHO-v0: a year's campaigns (gateway_*_runs.csv; ``_exact``: the estimate without
    OD errors; ``_srp10``: the truth's SRP 10% stronger than the models'), dV per year of each
    run (its dV over its time in the tube, 20 decisions per revolution of the 9:2 NRHO's
    period_days)."""
    print("| controller | runs a year in the tube | dV per year median / p95 (m/s) | mean distance "
          "median (km) | max distance median / p95 (km) | days in the tube median | maneuvers "
          "per year median | largest phase drift median (h) | OD position error RMS (km) | "
          "solve median / p99 (ms) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    for c in cases:
        with (HERE / f"{prefix}_{c}_runs.csv").open() as f:
            rows = list(csv.DictReader(f))
        days = [float(r["revolutions"]) * period_days for r in rows]
        per_year = sorted(
            float(r["dv_total_mps"]) / d * 365.25 for r, d in zip(rows, days, strict=True)
        )
        mean = sorted(float(r["distance_mean_km"]) for r in rows)
        worst = sorted(float(r["distance_max_km"]) for r in rows)
        est = sorted(float(r["est_position_rms_km"]) for r in rows)
        solve = sorted(float(r["solve_ms_median"]) for r in rows)
        p99 = sorted(float(r["solve_ms_p99"]) for r in rows)
        ok = sum(r["success"] == "True" for r in rows)
        burns = sorted(float(r["maneuvers"]) / d * 365.25 for r, d in zip(rows, days, strict=True))
        drift = sorted(24.0 * float(r["phase_drift_max_days"]) for r in rows)

        def q(v, f):
            return v[min(len(v) - 1, int(round(f * (len(v) - 1))))]

        print(f"| {c} | {ok}/{len(rows)} | {q(per_year, 0.5):.2f} / {q(per_year, 0.95):.2f} | "
              f"{q(mean, 0.5):.1f} | {q(worst, 0.5):.1f} / {q(worst, 0.95):.1f} | "
              f"{q(sorted(days), 0.5):.0f} | {q(burns, 0.5):.0f} | {q(drift, 0.5):.2f} | "
              f"{q(est, 0.5):.2f} | "
              f"{q(solve, 0.5):.2f} / {q(p99, 0.5):.1f} |")  # fmt: skip


def bicircular(period_days=6.5535):
    """BicircularNRHO-v0: as :func:`gateway` (bicircular_*_runs.csv), a revolution the periodic
    orbit's (two synodic months over nine)."""
    gateway(period_days, "bicircular", ("baseline", "xac", "baseline_exact", "xac_exact"))


def bicircular_tradeoff(period_days=6.5535):
    """BicircularNRHO-v0: as :func:`gateway_tradeoff` (bicircular_tradeoff[_exact].json)."""
    gateway_tradeoff(period_days, "bicircular")


def gateway_tradeoff(period_days=6.5233, prefix="gateway"):
    """GatewayNRHO-v0: dV against distance (gateway_tradeoff[_exact].json, 10 seeds of a year):
    the NMPC's R swept and x-axis-crossing control, dV per year from dV per revolution."""
    print(
        "| navigation | policy | runs a year in the tube | dV per year (m/s) | mean distance (km) |"
    )
    print("|---|---|---|---|---|")
    for name, label in ((f"{prefix}_tradeoff", "OD errors"), (f"{prefix}_tradeoff_exact", "exact")):
        data = json.loads((HERE / f"{name}.json").read_text())
        for r in data["policies"]:
            print(f"| {label} | {r['policy']} | {100 * r['success_rate']:.0f}% | "
                  f"{r['dv_per_rev_mps'] * 365.25 / period_days:.2f} | "
                  f"{r['distance_mean_km']:.1f} |")  # fmt: skip


FLOOR_ENVS = ("L1Lyapunov", "L2Lyapunov", "L1Halo", "L2Halo", "L1NRHO", "L2NRHO", "FamilyKeeping")
FLOQUET_ENVS = ("L2Halo", "L1Halo", "L1Lyapunov", "L2Lyapunov")


def _each(prefix, envs):
    """(env, data) of each ``{prefix}{env}.json`` there is."""
    for e in envs:
        p = HERE / f"{prefix}{e}.json"
        if p.exists():
            yield e, json.loads(p.read_text())


def floor():
    """The fuel floor per env (floor_*.json): the unstable multiplier and each version's dV per
    revolution at 10%, 50% and 90% of the family's chi range, and over the starting range."""
    print("| env | member | chi (km) | lambda_max | continuous | grid | navigation | issue's "
          "constant-rate estimate |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for e, d in _each("floor_", FLOOR_ENVS):
        for r in d["members"]:
            lam = "stable" if r["multiplier"] is None else f"{r['multiplier']:.4g}"
            print(f"| {e}-v0 | {r['at']} | {r['chi_km']:,.0f} | {lam} | "
                  + " | ".join(f"{r[v]['dv_per_rev_mps']:.3f}" for v in d["versions"])
                  + f" | {r['continuous']['formula_dv_per_rev_mps']:.3f} |")  # fmt: skip
        m = d["start_mean"]
        print(f"| {e}-v0 | starting range | {m['chi_km'][0]:,.0f}-{m['chi_km'][1]:,.0f} | | "
              + " | ".join(f"**{m[v]['dv_per_rev_mps']:.3f}**" for v in d["versions"]) + " | |")  # fmt: skip


def _ratio(r, key):
    v = r.get(key, math.nan)
    return "-" if v is None or not math.isfinite(v) else f"{v:.2f}"


def _front(curve, d):
    """The least dV a curve shows at mean distance d or closer: its interpolation at d (when d is
    inside it) or any of its points closer than d, whichever is less; its points that kept every
    episode in the tube only; NaN when d is closer than all of them."""
    pts = [(c["distance_mean_km"], c["dv_per_rev_mps"]) for c in curve if c["success_rate"] == 1.0]
    closer = [y for x, y in pts if x <= d]
    if not closer:
        return math.nan
    at = _curve_at(curve, d)
    return min(closer + ([at] if math.isfinite(at) else []))


def floquet(prefix="floquet_", envs=FLOQUET_ENVS):
    """Floquet-mode control against the NMPC's R curve and the floor (floquet_*.json): every
    point of both controllers with and without navigation, its dV over the other's curve at its
    own mean distance and over the floor's versions."""
    print("| env | controller | navigation | knob | in the tube | dV per rev (m/s) | mean / max "
          "distance (km) | ratio to the other's curve | to its front | to the grid floor | to the "
          "navigation floor |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for e, d in _each(prefix, envs):
        for name, rows in d["curves"].items():
            off = name.endswith("navigation off")
            ctrl = name.split(",")[0]
            other = ("floquet" if ctrl == "fixed_chi" else "fixed_chi") + (
                ", navigation off" if off else ""
            )
            for r in rows:
                knob = f"R {r['r']:g}" if "r" in r else f"{r['knob']} {r[r['knob']]:g}"
                front = math.nan
                if other in d["curves"]:
                    front = r["dv_per_rev_mps"] / _front(d["curves"][other], r["distance_mean_km"])
                print(f"| {e}-v0 | {ctrl} | {'off' if off else 'EKF'} | {knob} | "
                      f"{round(r['success_rate'] * r['episodes'])}/{r['episodes']} | "
                      f"{r['dv_per_rev_mps']:.3f} | {r['distance_mean_km']:.1f} / "
                      f"{r['distance_max_km']:.1f} | {_ratio(r, 'ratio_to_' + other)} | "
                      f"{_ratio({'f': front}, 'f')} | "
                      f"{_ratio(r, 'ratio_to_floor_grid')} | "
                      f"{_ratio(r, 'ratio_to_floor_navigation')} |")  # fmt: skip
        lv = d.get("floor", {}).get("dv_per_rev_mps", {})
        print(f"| {e}-v0 | floor | | | | " + ", ".join(f"{k} {v:.3f}" for k, v in lv.items())
              + " | | | | | |")  # fmt: skip


def floquet_centre():
    """How Floquet-mode control holds the centre, on tuning seeds (floquet_centre_*.json)."""
    print("| navigation | policy | in the tube | dV per rev (m/s) | mean / max distance (km) |")
    print("|---|---|---|---|---|")
    for nav in ("false", "true"):
        p = HERE / f"floquet_centre_L2Halo_nav_{nav}.json"
        if not p.exists():
            continue
        for r in json.loads(p.read_text()):
            print(f"| {'off' if nav == 'false' else 'EKF'} | {r['policy']} | "
                  f"{100 * r['success_rate']:.0f}% | {r['dv_per_rev_mps']:.3f} | "
                  f"{r['distance_mean_km']:.1f} / {r['distance_max_km']:.1f} |")  # fmt: skip


def learned_floor():
    """The learned-comparator envs' figures with the Floquet curve and the floor."""
    floquet("tradeoff_floor_", ("L2Halo", "L2NRHO", "L1Lyapunov"))
    for e, d in _each("tradeoff_floor_", ("L2Halo", "L2NRHO", "L1Lyapunov")):
        print(f"\n{e}-v0 policies:")
        for r in d["policies"]:
            print(f"| {r['policy']} | {100 * r['success_rate']:.0f}% | {r['dv_per_rev_mps']:.3f} | "
                  f"{r['distance_mean_km']:.1f} | to fixed_chi {_ratio(r, 'ratio_to_fixed_chi')} "
                  f"| to floquet {_ratio(r, 'ratio_to_floquet')} | to the grid floor "
                  f"{_ratio(r, 'ratio_to_floor_grid')} | to the navigation floor "
                  f"{_ratio(r, 'ratio_to_floor_navigation')} |")  # fmt: skip


#: The tables, in the order ``python docs/figures/tables.py`` prints them; the docs' results pages
#: name them (``results-table`` in docs/conf.py).
def _learned():
    """docs/figures/learned.py, the tables of issue 30's runs (loaded from this folder)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("learned_tables", HERE / "learned.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def learned_floquet_runs():
    """Residual PPO on Floquet-mode control, each training run on the held-out seeds."""
    m = _learned()
    m.training_table(_load("learned_runs.json"), m._evaluations())


def learned_floquet_references():
    """Floquet-mode control and the shipped policies on the same seeds."""
    m = _learned()
    m.references_table(m._evaluations())


def learned_memory():
    """Memory (4 frames) against none, the same env, seeds and budget."""
    m = _learned()
    m.memory_table(_load("learned_runs.json"), m._evaluations())


TABLES = ("families", "fuel", "presets", "montecarlo", "compare", "sweeps", "chi", "strategies",
          "nav", "filter_model", "rti", "rti_split", "xac", "learned", "gateway",
          "gateway_tradeoff", "bicircular", "bicircular_tradeoff", "floor", "floquet",
          "floquet_centre", "learned_floor", "learned_floquet_runs",
          "learned_floquet_references", "learned_memory")  # fmt: skip


if __name__ == "__main__":
    for w in sys.argv[1:] or TABLES:
        print(f"\n## {w}\n")
        name, _, arg = w.partition(":")
        try:
            globals()[name](*([arg] if arg else []))
        except FileNotFoundError as exc:
            print(f"(no data: {exc.filename})")
