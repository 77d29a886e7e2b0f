"""Rollouts, their summaries and the ``lunar-gym simulate`` command."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest

import lunar_gym  # noqa: F401
from controllers import ZeroPolicy
from lunar_gym.cli import main
from lunar_gym.rollout import rollout

SIMULATE_KEYS = {
    "env", "controller", "seed", "revolutions", "np", "nc", "substeps", "solver",
    "dv_total_mps", "dv_per_rev_mps", "distance_mean_km", "distance_max_km", "chi_drift_km",
    "solve_ms_median", "solve_ms_p95", "solver_failures", "est_position_rms_km",
    "est_velocity_rms_mps", "success",
}  # fmt: skip


def test_rollout_series_and_summary_agree_with_the_env():
    env = gym.make("lunar_gym/L2Halo-v0", revolutions=1)
    r = rollout(env, ZeroPolicy(), seed=0)
    n = r.dv_mps.size
    assert r.truth.shape == (n + 1, 6) and r.estimate.shape == (n + 1, 6)
    assert r.distance_km.shape == r.chi.shape == r.time_days.shape == (n + 1,)
    assert r.solve_ms.shape == (n,) and np.all(r.dv_mps == 0)
    s = r.summary
    assert s["dv_total_mps"] == 0 and s["distance_max_km"] == pytest.approx(r.distance_km.max())
    sys_ = env.unwrapped.system
    err = sys_.to_km(np.linalg.norm(r.estimate[:, :3] - r.truth[:, :3], axis=1))
    assert s["est_position_rms_km"] == pytest.approx(np.sqrt(np.mean(err**2)), rel=1e-12)
    assert s["success"] == r.success and (s["termination"] == "") == r.success
    assert s["maneuvers"] == 0 and math.isnan(s["phase_drift_max_days"])  # no baseline here
    # the same seed again: the same episode
    again = rollout(env, ZeroPolicy(), seed=0)
    assert np.array_equal(again.truth, r.truth)


def test_simulate_writes_its_summary_and_plot(tmp_path, capsys):
    out, png = tmp_path / "s.json", tmp_path / "s.png"
    code = main(["simulate", "--env", "lunar_gym/L2Halo-v0", "--controller", "fixed_chi",
                 "--revs", "1", "--seed", "3", "--json", str(out), "--plot", str(png)])  # fmt: skip
    assert code == 0
    summary = json.loads(out.read_text())
    assert SIMULATE_KEYS <= set(summary)
    assert summary["success"] is True and summary["np"] == 8 and summary["solver"] == "rti"
    assert png.stat().st_size > 20_000
    text = capsys.readouterr().out
    assert "dV total" in text and "m/s" in text and "stayed in the tube" in text


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--env", "lunar_gym/Nowhere-v0"], "unknown env"),
        (["--controller", "fixed_chi", "--np", "2", "--nc", "3"], "nc"),
        (["--solver", "snopt"], "--solver must be one of 'gauss_newton'"),
        (["--np", "0"], "--np must be an integer >= 1, got 0"),
        (["--nc", "0"], "--nc must be an integer >= 1, got 0"),
        (["--substeps", "0"], "--substeps must be an integer >= 1, got 0"),
        (["--past-nc", "drift"], "--past-nc must be one of 'hold'"),
        (["--revs", "-1"], "--revs must be a finite number > 0, got -1.0"),
        (["--disturbance", "storm"], "storm"),
        (["--env-arg", "tube_radius_km"], "--env-arg must be KEY=VALUE, got 'tube_radius_km'"),
        (["--env-arg", "tube_radius_km=-5"], "tube_radius_km must be"),  # the env's own name
    ],
)
def test_simulate_rejects_bad_arguments(argv, match, capsys):
    assert main(["simulate", "--revs", "0.1", *argv]) == 2
    assert match in capsys.readouterr().err


def test_simulate_rejects_unknown_controllers_and_revolutions(capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "--controller", "pid"])
    with pytest.raises(SystemExit):
        main(["simulate", "--revs", "many"])


class Coasting(ZeroPolicy):
    """A controller of the tests' own, made as ``cls(env, **kwargs)`` like every named one."""

    def __init__(self, env, gain: float = 0.0):
        self.gain = gain


def test_one_entry_in_the_policy_specs_registers_a_controller(monkeypatch, capsys):
    from controllers import specs

    monkeypatch.setitem(specs.NAMED, "coasting", (__name__, "Coasting"))
    policy = specs.make_policy("coasting,gain=0.5", gym.make("lunar_gym/L2Halo-v0"))
    assert isinstance(policy, Coasting) and policy.gain == 0.5
    assert "coasting" in specs.controller_names() and "coasting" in specs.policy_forms()
    assert main(["simulate", "--controller", "coasting", "--revs", "0.1"]) == 0
    assert "coasting" in capsys.readouterr().out


def test_the_command_lines_nmpc_strategies_are_the_nmpcs():
    from controllers import specs
    from controllers.nmpc import STRATEGIES
    from lunar_gym import cli

    # one home per name: the command line reads the policy specs' names, which read the NMPC's
    assert (
        cli.STRATEGIES is STRATEGIES and specs.controller_names()[: len(STRATEGIES)] == STRATEGIES
    )
    assert set(specs.controller_names()) == set(STRATEGIES) | {
        "zero",
        "xac",
        "xac_fit",
        "floquet",
        "baseline",
    }
    simulate = cli.build_parser()._subparsers._group_actions[0].choices["simulate"]
    choices = next(a.choices for a in simulate._actions if a.dest == "controller")
    assert tuple(choices) == specs.controller_names()
    for sub in ("sweep", "nav", "distill"):  # the commands that need an NMPC
        with pytest.raises(SystemExit):
            cli.build_parser().parse_args([sub, "--controller", "xac"])
