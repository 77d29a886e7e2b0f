"""95% bootstrap intervals of the evaluations' figures over episodes (issue 31, item 5)."""

import json

import numpy as np
import pytest

from lunar_gym.cli import main as cli
from lunar_gym.experiments import CampaignConfig, summarize_campaign
from lunar_gym.intervals import INTERVAL_KEYS, bootstrap_interval, episode_intervals

FIGURES = [k.removesuffix("_ci95") for k in INTERVAL_KEYS]


def _episodes(n, seed=1):
    rng = np.random.default_rng(seed)
    revs = np.full(n, 10.0)
    revs[0] = 3.5  # an episode that ended early
    success = np.ones(n, bool)
    success[0] = False
    return rng.gamma(2.0, 1.0, n), revs, rng.normal(12.0, 3.0, n), success


def test_intervals_contain_their_figure_and_are_seeded():
    dv, revs, dist, success = _episodes(20)
    a = episode_intervals(dv, revs, dist, success)
    assert a == episode_intervals(dv, revs, dist, success)  # the same episodes, the same interval
    assert a != episode_intervals(dv, revs, dist, success, rng=np.random.default_rng(7))
    points = (dv.sum() / revs.sum(), dist.mean(), success.mean())
    for key, value in zip(INTERVAL_KEYS, points, strict=True):
        lo, hi = a[key]
        assert lo < value < hi
    wider = episode_intervals(*(x[:6] for x in (dv, revs, dist, success)))
    assert np.ptp(wider["distance_mean_km_ci95"]) > np.ptp(a["distance_mean_km_ci95"])


def test_an_interval_of_episodes_that_all_agree_has_no_width():
    def mean(x, axis):
        return np.mean(x, axis=axis)

    assert bootstrap_interval((np.ones(10),), mean) == [1.0, 1.0]
    assert bootstrap_interval((np.array([2.5]),), mean) == [2.5, 2.5]


def test_a_campaign_summary_carries_the_intervals():
    dv, revs, dist, success = _episodes(30)
    rows = [{"dv_total_mps": a, "revolutions": b, "distance_mean_km": c, "success": bool(d),
             "distance_start_km": 10.0, "convergence_days": 1.0, "solve_ms_median": 1.0,
             "solve_ms_p99": 1.0, "solve_ms_max": 1.0, "solver_failures": 0}
            for a, b, c, d in zip(dv, revs, dist, success, strict=True)]  # fmt: skip
    summary = summarize_campaign(CampaignConfig("lunar_gym/L2Halo-v0", None), rows, 1.0)
    assert summary["dv_per_rev_mps"] == pytest.approx(dv.sum() / revs.sum())
    for key, figure in zip(INTERVAL_KEYS, FIGURES, strict=True):
        lo, hi = summary[key]
        assert lo <= summary[figure] <= hi


def test_evaluate_json_rows_carry_the_intervals(tmp_path, capsys):
    out = tmp_path / "evaluate.json"
    argv = ["evaluate", "--env", "L2Halo-v0", "--episodes", "4", "--revs", "0.5", "--policy", "zero",
            "--json", str(out)]  # fmt: skip
    assert cli(argv) == 0
    assert "95% bootstrap" in capsys.readouterr().out
    (row,) = json.loads(out.read_text())
    for key, figure in zip(INTERVAL_KEYS, FIGURES, strict=True):
        lo, hi = row[key]
        assert lo <= row[figure] <= hi
    assert row["distance_mean_km_ci95"][0] < row["distance_mean_km_ci95"][1]


class _Run:
    def __init__(self, dv, revs, dist):
        self.summary = {"dv_total_mps": dv, "revolutions": revs, "distance_mean_km": dist}


def test_a_ratio_to_a_curve_carries_an_interval_over_the_seeds():
    from lunar_gym.experiments import curve_ratio, ratio_interval

    rng = np.random.default_rng(3)
    n = 20
    noise = rng.normal(0.0, 1.0, n)  # the seeds' own difficulty, shared by every policy
    curve = [[_Run(10 * (2.0 - 0.1 * d) + noise[i], 10.0, d + 0.3 * noise[i]) for i in range(n)]
             for d in (5.0, 10.0, 15.0)]  # fmt: skip
    mine = [_Run(10 * 1.2 + noise[i], 10.0, 9.0 + 0.3 * noise[i]) for i in range(n)]
    points = [{"distance_mean_km": np.mean([r.summary["distance_mean_km"] for r in c]),
               "dv_per_rev_mps": np.mean([r.summary["dv_total_mps"] for r in c]) / 10.0}
              for c in curve]  # fmt: skip
    value = curve_ratio(points, np.mean([r.summary["distance_mean_km"] for r in mine]),
                        np.mean([r.summary["dv_total_mps"] for r in mine]) / 10.0)  # fmt: skip
    lo, hi = ratio_interval(curve, mine)
    assert lo < value < hi and hi - lo < 0.2
    far = [_Run(1.0, 10.0, 50.0) for _ in range(n)]  # beyond the curve: no ratio, no interval
    assert np.isnan(ratio_interval(curve, far)).all()


def test_tradeoff_json_carries_the_intervals(tmp_path, capsys):
    argv = ["tradeoff", "--env", "L2Halo-v0", "--r", "0.3,3", "--episodes", "3", "--revs", "0.25",
            "--policy", "zero", "--out", str(tmp_path)]  # fmt: skip
    assert cli(argv) == 0
    assert "95% bootstrap" in capsys.readouterr().out
    result = json.loads((tmp_path / "tradeoff.json").read_text())
    for row in [*result["curves"]["fixed_chi"], *result["policies"]]:
        for key, figure in zip(INTERVAL_KEYS, FIGURES, strict=True):
            assert row[key][0] <= row[figure] <= row[key][1]
    assert len(result["policies"][0]["ratio_to_fixed_chi_ci95"]) == 2
