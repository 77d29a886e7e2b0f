"""Campaigns (process pool, Dask, resume), sweeps, comparisons and the navigation study."""

from __future__ import annotations

import csv
import functools
import json

import numpy as np
import pytest

import lunar_gym  # noqa: F401
from lunar_gym.cli import main, make_policy
from lunar_gym.experiments import (
    RUN_COLUMNS,
    TIMING_COLUMNS,
    CampaignConfig,
    read_runs,
    run_campaign,
)

CONFIG = CampaignConfig(
    "lunar_gym/L2Halo-v0",
    functools.partial(make_policy, controller="fixed_chi"),
    {"revolutions": 1.0},
    label="fixed_chi",
)


def _untimed(rows):
    """The rows' columns but the timings, NaN as None (so that equal rows compare equal)."""

    def value(v):
        return None if isinstance(v, float) and np.isnan(v) else v

    return sorted(
        (tuple(value(r[k]) for k in RUN_COLUMNS if k not in TIMING_COLUMNS) for r in rows),
        key=lambda t: t[0],
    )


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    summary = run_campaign(CONFIG, 4, out, workers=1, progress=False)
    return out, summary


def test_campaign_files_and_summary(serial):
    out, summary = serial
    rows = read_runs(out / "runs.csv")
    assert [r["seed"] for r in rows] == [0, 1, 2, 3]
    assert json.loads((out / "summary.json").read_text()) == summary
    for key in ("env", "runs", "revolutions", "success_rate", "dv_total_mps_median",
                "dv_total_mps_p95", "convergence_days_median", "solve_ms_median", "wall_s"):  # fmt: skip
        assert key in summary
    assert summary["runs"] == 4 and summary["success_rate"] == 1.0


def test_a_serial_campaign_freezes_the_collector_while_it_runs(serial, tmp_path, monkeypatch):
    """After its first run (the env and the policy made) until it ends, so that the collector's
    full passes do not traverse them inside timed solves; the process is left as it was."""
    import gc

    from lunar_gym import experiments

    seen = []
    real = experiments.run_one

    def spy(seed, config):
        seen.append(gc.get_freeze_count())
        return real(seed, config)

    monkeypatch.setattr(experiments, "run_one", spy)
    gc.unfreeze()
    run_campaign(CONFIG, 3, tmp_path, workers=1, progress=False)
    assert seen[0] == 0 and seen[1] > 1000 and seen[2] > 1000
    assert gc.get_freeze_count() == 0


def test_process_pool_and_dask_give_the_serial_results(serial, tmp_path):
    out, _ = serial
    want = _untimed(read_runs(out / "runs.csv"))
    run_campaign(CONFIG, 4, tmp_path / "pool", workers=2, progress=False)
    assert _untimed(read_runs(tmp_path / "pool" / "runs.csv")) == want
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:  # fmt: skip
        run_campaign(CONFIG, 4, tmp_path / "dask", scheduler=cluster.scheduler_address,
                     progress=False)  # fmt: skip
    assert _untimed(read_runs(tmp_path / "dask" / "runs.csv")) == want


def test_a_rerun_skips_finished_seeds_and_redoes_a_cut_line(serial, tmp_path):
    out, _ = serial
    src = (out / "runs.csv").read_text().splitlines(keepends=True)
    path = tmp_path / "runs.csv"
    path.write_text("".join(src[:3]) + src[3][:25])  # two runs, then a line cut by a crash
    run_campaign(CONFIG, 4, tmp_path, workers=1, progress=False)
    with path.open() as f:
        seeds = [int(r["seed"]) for r in csv.DictReader(f)]
    assert sorted(seeds) == [0, 1, 2, 3] and seeds[:2] == [0, 1]  # 2 and 3 run again, once each
    assert _untimed(read_runs(path)) == _untimed(read_runs(out / "runs.csv"))


def test_a_rerun_refuses_a_folder_of_another_campaign(serial, tmp_path):
    """campaign.json records the env's resolved arguments and the policy: resuming the same
    campaign adds nothing, another env argument or controller fails naming what differs (the
    runs are left as they were)."""
    import shutil

    out, _ = serial
    record = json.loads((out / "campaign.json").read_text())
    assert record["kwargs"]["family"] == "L2_halo_south"  # from the registry, not the config
    assert record["kwargs"]["revolutions"] == 1.0
    assert record["policy"]["keywords"] == {"controller": "fixed_chi"}
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    before = (copy / "runs.csv").read_text()
    run_campaign(CONFIG, 4, copy, workers=1, progress=False)
    assert (copy / "runs.csv").read_text() == before
    other = CampaignConfig(CONFIG.env_id, CONFIG.policy_factory, {"revolutions": 2.0},
                           label=CONFIG.label)  # fmt: skip
    with pytest.raises(ValueError, match="another campaign.*kwargs.revolutions"):
        run_campaign(other, 4, copy, workers=1, progress=False)
    zero = CampaignConfig(CONFIG.env_id, functools.partial(make_policy, controller="zero"),
                          CONFIG.env_kwargs, label=CONFIG.label)  # fmt: skip
    with pytest.raises(ValueError, match="differing: policy"):
        run_campaign(zero, 4, copy, workers=1, progress=False)
    assert (copy / "runs.csv").read_text() == before


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["montecarlo", "--env", "Nowhere-v0", "--out", "x"], "unknown env"),
        (["montecarlo", "--runs", "0", "--out", "x"], "--runs must be an integer >= 1, got 0"),
        (["montecarlo", "--workers", "0", "--out", "x"], "--workers must be an integer >= 1"),
        (["montecarlo", "--converge-km", "-1", "--out", "x"], "--converge-km must be"),
        (["montecarlo", "--np", "2", "--nc", "3", "--out", "x"], "nc"),
        (["montecarlo", "--scheduler", "tcp://127.0.0.1:9", "--runs", "1", "--out", "x"],
         "cannot reach the Dask scheduler"),
        (["sweep", "--np", "2..x", "--out", "x"], "--np must be a range of integers >= 1"),
        (["sweep", "--np", "1..2", "--nc", "3..4", "--out", "x"], "Nc <= Np"),
        (["compare", "--strategies", "fixed_chi,pid", "--out", "x"],
         "--strategies must be one of 'fixed_chi'"),
        (["evaluate", "--episodes", "0"], "--episodes must be an integer >= 1, got 0"),
        (["distill", "--iterations", "0", "--out", "x"], "--iterations must be an integer >= 1"),
        (["train", "--algo", "sac", "--steps", "0", "--out", "x"],
         "--steps must be an integer >= 1, got 0"),
    ],
)  # fmt: skip
def test_bad_study_arguments_fail_fast(argv, match, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "x" / "runs.csv").exists()


@pytest.mark.parametrize(
    "argv",
    [
        ["montecarlo", "--runs", "1", "--revs", "0.1"],
        ["sweep", "--np", "2", "--nc", "1", "--revs", "0.1"],
        ["compare", "--revs", "0.1"],
        ["nav", "--revs", "0.1"],
        ["distill"],
        ["train", "--algo", "sac", "--steps", "10"],
        ["families", "build", "--family", "L1_lyapunov"],
    ],
)  # fmt: skip
def test_out_onto_an_existing_file_is_a_one_line_error(argv, tmp_path, capsys):
    file = tmp_path / "taken"
    file.write_text("not a folder")
    assert main([*argv, "--out", str(file)]) == 2
    err = capsys.readouterr().err
    want = f"--out must be a folder (it is an existing file), got '{file}'"
    assert err == f"lunar-gym: error: {want}\n"
    assert file.read_text() == "not a folder"


def test_a_file_system_error_is_a_one_line_error(tmp_path, capsys):
    folder = tmp_path / "a_folder"
    folder.mkdir()
    argv = ["simulate", "--controller", "zero", "--revs", "0.05", "--json", str(folder)]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.startswith("lunar-gym: error: ") and err.count("\n") == 1 and str(folder) in err


def test_sweep_compare_and_nav_write_their_figures(tmp_path, capsys):
    assert main(["sweep", "--np", "2..3", "--nc", "1..2", "--revs", "0.5", "--out",
                 str(tmp_path / "sw")]) == 0  # fmt: skip
    with (tmp_path / "sw" / "sweep.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["np"], r["nc"]) for r in rows] == [("2", "1"), ("2", "2"), ("3", "1"), ("3", "2")]
    assert (tmp_path / "sw" / "sweep.png").stat().st_size > 10_000
    assert main(["compare", "--revs", "1", "--strategies", "fixed_chi,reference_trajectory",
                 "--out", str(tmp_path / "cp")]) == 0  # fmt: skip
    with (tmp_path / "cp" / "compare.csv").open() as f:
        assert [r["strategy"] for r in csv.DictReader(f)] == ["fixed_chi", "reference_trajectory"]
    assert main(["nav", "--revs", "1", "--out", str(tmp_path / "nv")]) == 0
    assert (tmp_path / "nv" / "nav.png").stat().st_size > 10_000
    assert "estimation error RMS" in capsys.readouterr().out


def test_convergence_is_reaching_the_family_and_staying_a_revolution():
    from types import SimpleNamespace

    from lunar_gym.experiments import convergence_days

    t = np.arange(61) * 0.5
    d = np.full(61, 5.0)
    d[:10] = 40.0  # a transient over the first 10 samples
    d[20] = 40.0  # one excursion after 10 samples below: not yet a revolution (20 samples)
    r = SimpleNamespace(success=True, distance_km=d, time_days=t, impulses_per_rev=20)
    assert convergence_days(r, 15.0) == t[21]  # below from sample 21 on, for 40 samples
    d[20] = 5.0
    assert convergence_days(r, 15.0) == t[10]
    assert convergence_days(r, 15.0, hold_revolutions=2.4) == t[10]  # 48 steps: 49 samples
    assert np.isnan(convergence_days(r, 15.0, hold_revolutions=3.0))  # never held that long
    r.distance_km = np.full(61, 5.0)
    assert convergence_days(r, 15.0) == 0.0
    r.distance_km = np.full(61, 50.0)
    assert np.isnan(convergence_days(r, 15.0))


def test_families_plot_draws_the_papers_figure(tmp_path):
    png = tmp_path / "family.png"
    assert main(["families", "plot", "L2_nrho_south", "--members", "6", "--out", str(png)]) == 0
    assert png.stat().st_size > 50_000
