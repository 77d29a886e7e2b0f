"""The ``lunar-gym`` command: the one place that prints and the composition root.

Subcommands
-----------
``families list [--json]``
    One row per family of the shipped catalogue: the members' extent (count, Jacobi, period,
    perilune) and the family model's range (chi, Jacobi, period) with its held-out fit errors.
``families plot FAMILY --out PNG [--members N]``
    The paper's family figures: members coloured by chi, the sub-manifolds' boundaries, and what chi
    and nu mean on one member.
``families build [--family NAME ...] [--mu MU] [--out DIR]``
    Rebuild the catalogue deterministically (continuation, sampling, fits) with a progress bar. With
    the default mu it rewrites the shipped data; another mu writes to ``--out`` (default: the cache).
``orbit FAMILY (--jacobi C | --chi KM | --period TU) [--mu MU [--build]] [--json]``
    Every member matching, each corrected afresh. At another mu the shipped members are
    re-corrected; ``--build`` first builds the family at that mu (said on stderr, then cached).
``simulate --env ID --controller NAME [--revs N] [--seed S] [...]``
    One closed-loop episode of a controller (a name of :func:`controllers.specs.controller_names`:
    an NMPC strategy, ``zero``, ``xac``, ``baseline``) and its summary; also ``[--np N --nc N
    --substeps N] [--solver NAME] [--past-nc hold|coast] [--disturbance PRESET] [--plot PNG]
    [--json FILE] [--video MP4]``.
``montecarlo --env ID --runs N --revs N [--workers N | --scheduler ADDRESS] --out DIR``
    One episode per seed; ``DIR/runs.csv`` (written as runs finish; a rerun skips finished seeds),
    ``DIR/summary.json`` and ``DIR/histograms.png``.
``sweep --env ID --np 2..10 --nc 1..5 --revs 10 --out DIR``
    Average ``|dV|`` and compute time per impulse over (Np, Nc): ``DIR/sweep.csv``, ``DIR/sweep.png``.
``compare --env ID --revs N --strategies A,B,... [--seed S] --out DIR``
    The strategies on the same seed: ``DIR/compare.png`` and ``DIR/compare.csv``, a table printed.
``nav --env ID --revs N [--seed S] --out DIR``
    The NMPC with the EKF: ``DIR/nav.png`` (truth and estimate, delta chi, dV, errors and 3 sigma).
``train --algo ppo|sac|td3 --env ID (--steps N | --minutes M) --out DIR [--residual BASE] ...``
    (also ``--env-arg K=V``, ``--algo-arg K=V``, ``--n-envs K``, ``--seed S``,
    ``--floquet-observation``, ``--frames K``)
    A Stable-Baselines3 agent (the ``rl`` extra), from scratch or as a correction of a base policy:
    ``DIR/best.npz`` (the network), ``DIR/best.zip``, ``DIR/last.zip``, ``DIR/evaluations.csv``
    (held-out evaluations against steps and wall time); resumable.
``plot-training RUN [RUN ...] --out PNG [--reference EVAL.json]``
    Learning curves (median and spread over the runs of one algorithm) of success rate and dV.
``distill --env ID --out DIR [--iterations N] [--episodes N] [--dataset ID_OR_DIR]``
    Behaviour cloning with DAgger from the NMPC, or from a dataset's rollouts with
    ``--dataset``: ``DIR/distilled.npz``.
``dataset --env ID --policy SPEC --episodes N --out DIR [--id ID]``
    One episode per seed of a policy as a Minari dataset (the ``data`` extra) in the datasets
    folder ``DIR``: observations, actions, rewards, terminations, truncations and the infos of
    :data:`lunar_gym.datasets.INFO_KEYS`.
``tradeoff --env ID [--strategies fixed_chi,...] [--r 0.01,...,3] [--policy SPEC ...] --out DIR``
    dV per revolution against mean distance on the same seeds: NMPC strategies with their impulse
    weight R swept (curves) and other policies, with each policy's dV over a curve's at its own
    mean distance; ``--floquet-sweep KNOB=V,...`` adds Floquet-mode control's curve,
    ``--floor`` the fuel floor as lines, ``--with [LABEL=]FILE`` another result's rows (e.g.
    flown with the navigation off).
``floor --env ID [--chi-km X] [--json]``
    The fuel floor: per member (10%, 50%, 90% of the family's chi range, or the one at X km) the
    unstable Floquet exponent and the least dV per revolution that keeps that mode bounded,
    ``continuous``, on the decision ``grid`` and with the env's ``navigation``
    (:mod:`lunar_gym.floor`), and the mean over the episodes' starting range.
``evaluate --env ID --episodes N --policy SPEC [--policy SPEC ...] [--json FILE] [--plot PNG]``
    Every policy (``nmpc:STRATEGY``, ``zero``, ``pretrained``, ``pretrained:residual``, a network
    ``.npz``, an SB3 ``.zip``) on the same seeds: success rate, dV per revolution, distances (each
    with its 95% bootstrap interval over the episodes, :mod:`lunar_gym.intervals`), compute time
    per action; ``--video DIR`` records each policy's first episodes.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

from controllers.learned import ALGOS
from controllers.nmpc import PAST_NC, SOLVERS, NMPCSettings
from controllers.residual import DEFAULT_SCALE
from controllers.specs import STRATEGIES, controller_names, policy_forms
from controllers.specs import make_policy as policy_from_spec
from lunar_gym import catalogue
from lunar_gym.orbits.families import family_names, stability_index
from lunar_gym.system import PAPER_MU, CR3BPSystem
from lunar_gym.validation import (
    ParameterError,
    check_choice,
    check_integer,
    check_number,
    check_output_dir,
    parse_value,
)

__all__ = ["main", "build_parser"]

#: The flag a :class:`~lunar_gym.validation.ParameterError` is reported under, by the parameter it
#: names: the objects' parameters (``np_`` of the NMPC, ``runs`` of a campaign, ...) and the
#: commands' own arguments (argparse's names). A parameter not listed keeps its name; so do env
#: arguments, which ``--env-arg KEY=VALUE`` passes under their own names (see :func:`_make_env`).
FLAGS = {
    "np_": "--np", "np": "--np", "nc": "--nc", "substeps": "--substeps", "solver": "--solver",
    "past_nc": "--past-nc", "controller": "--controller", "strategies": "--strategies",
    "runs": "--runs", "workers": "--workers", "episodes": "--episodes", "steps": "--steps",
    "iterations": "--iterations", "n_envs": "--n-envs", "hidden": "--hidden", "revs": "--revs",
    "converge_km": "--converge-km", "seed": "--seed", "out": "--out", "env_arg": "--env-arg",
    "jacobi": "--jacobi", "chi": "--chi", "period": "--period", "minutes": "--minutes",
    "algo_arg": "--algo-arg", "residual_scale": "--residual-scale", "residual": "--residual",
    "eval_episodes": "--eval-episodes", "eval_freq": "--eval-freq", "threads": "--threads",
    "policy": "--policy", "algo": "--algo", "chi_km": "--chi-km", "versions": "--versions",
    "video_episodes": "--video-episodes", "dataset": "--dataset", "frames": "--frames",
}  # fmt: skip


def _system(mu: float | None) -> CR3BPSystem:
    return CR3BPSystem.earth_moon() if mu is None else CR3BPSystem.earth_moon(mu)


def _fmt_range(r, fmt="{:,.0f}"):
    return "-" if r is None else f"{fmt.format(r[0])} .. {fmt.format(r[1])}"


#: What the bracketed intervals of the evaluation tables are (:mod:`lunar_gym.intervals`).
_CI_NOTE = (
    "[..]: 95% bootstrap intervals (BCa) over the episodes: of the success rate, of total dV over "
    "total revolutions and of the mean of the episodes' mean distances"
)


def _with_ci(row: dict, key: str, fmt: str, scale: float = 1.0) -> str:
    """``row[key]`` and its interval ``row[key + "_ci95"]``, each in ``fmt`` times ``scale``:
    ``0.183 [0.170, 0.197]`` (the figure alone when the row has no interval)."""
    text = fmt.format(scale * row[key])
    ci = row.get(f"{key}_ci95")
    if ci is None:
        return text
    return f"{text} [{fmt.format(scale * ci[0])}, {fmt.format(scale * ci[1])}]"


def _ci_cells(r: dict) -> str:
    """The success rate (%), dV per revolution (m/s) and mean distance (km) of an evaluation row
    with their intervals, as the columns of ``evaluate``'s and ``tradeoff``'s tables."""
    return (f"{_with_ci(r, 'success_rate', '{:.0f}', 100):>17} "
            f"{_with_ci(r, 'dv_per_rev_mps', '{:.3f}'):>21} {_with_ci(r, 'distance_mean_km', '{:.1f}'):>18}")  # fmt: skip


def _cmd_families_list(args) -> int:
    manifest = catalogue.read_manifest()
    rows = []
    for name in family_names():
        e = manifest["families"].get(name)
        if e is None:
            continue
        every = e["catalogue"]
        rows.append(
            {
                "name": name,
                "members": every["members"],
                "jacobi_range": every["jacobi_range"],
                "period_range_days": every["period_range_days"],
                "perilune_range_km": every["perilune_range_km"],
                "chi_range_km": every["chi_range_km"],
                "max_closure": every["max_closure"],
                "multiple_shooting_members": every["multiple_shooting_members"],
                "chi_definition": e["chi_definition"],
                "model": {
                    "members": e["members"],
                    "chi_range": e["chi_range"],
                    "chi_range_km": e["chi_range_km"],
                    "chi_paper_range_km": e["chi_paper_range_km"],
                    "jacobi_range": e["jacobi_range"],
                    "period_range_days": e["period_range_days"],
                    "perilune_range_km": e["perilune_range_km"],
                },
                "basis": e["fit"]["default"]["basis"],
                "fit_max_position_km": e["fit_max_position_km"],
                "fit_max_velocity_mps": e["fit_max_velocity_mps"],
                "paper_fit_max_position_km": e["fit"]["paper"]["max_position_km"],
            }
        )
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"catalogue: mu = {manifest['mu']}, {len(rows)} families")
    print("members (every orbit `lunar-gym orbit` answers with):")
    print(
        f"{'family':<16} {'members':>7}  {'Jacobi':>15}  {'period (days)':>13}  "
        f"{'perilune (km)':>17}  {'max closure':>11}"
    )
    for r in rows:
        print(
            f"{r['name']:<16} {r['members']:>7}  {_fmt_range(r['jacobi_range'], '{:.5f}'):>15}  "
            f"{_fmt_range(r['period_range_days'], '{:.2f}'):>13}  "
            f"{_fmt_range(r['perilune_range_km']):>17}  {r['max_closure']:>11.1e}"
        )
    print("family models (the envs' sub-range, held-out errors):")
    print(
        f"{'family':<16} {'members':>7}  {'chi (km)':>20}  {'Jacobi':>15}  {'period (days)':>13}"
        f"  {'fit max km':>10}  {'fit max m/s':>11}"
    )
    for r in rows:
        m = r["model"]
        print(
            f"{r['name']:<16} {m['members']:>7}  {_fmt_range(m['chi_range_km']):>20}  "
            f"{_fmt_range(m['jacobi_range'], '{:.5f}'):>15}  "
            f"{_fmt_range(m['period_range_days'], '{:.2f}'):>13}  "
            f"{r['fit_max_position_km']:>10.3f}  {r['fit_max_velocity_mps']:>11.5f}"
        )
    return 0


def _cmd_families_plot(args) -> int:
    from lunar_gym.plotting import plot_family

    check_integer(args.members, "members", 2)
    plot_family(catalogue.load_family(args.family), args.out, n_members=args.members)
    print(f"{args.family}: {args.out}")
    return 0


def _cmd_families_build(args) -> int:
    system = _system(args.mu)
    if args.out is not None:
        out = check_output_dir(args.out, "out")
    else:
        out = catalogue.DATA_DIR if system.mu == PAPER_MU else catalogue.cache_dir(system.mu)
    names = args.family or None
    built = catalogue.build_catalogue(
        system, names, out_dir=out, progress=False if args.quiet else None
    )
    for name, item in built.items():
        r = item["report"]
        print(
            f"{name}: {r['members']} members, fit max {r['fit_max_position_km']:.3f} km / "
            f"{r['fit_max_velocity_mps']:.5f} m/s (held out)"
        )
    print(f"written to {out}")
    return 0


def _cmd_orbit(args) -> int:
    system = _system(args.mu)
    chi = None if args.chi is None else system.from_km(check_number(args.chi, "chi"))
    if args.build and not catalogue.is_built(args.family, system):
        out = catalogue.cache_dir(system.mu)
        print(
            f"lunar-gym: building {args.family} for mu = {system.mu!r} (not shipped; a "
            f"continuation and fits, cached for next time) into {out}",
            file=sys.stderr,
        )
        catalogue.build_catalogue(system, [args.family], out_dir=out, progress=None)
    recs = catalogue.find_members(
        args.family, jacobi=args.jacobi, chi=chi, period=args.period, system=system
    )
    rows = []
    for r in recs:
        rows.append(
            {
                "family": args.family,
                "mu": system.mu,
                "chi": float(r["chi"]),
                "chi_km": float(system.to_km(r["chi"])),
                "chi_paper_km": float(system.to_km(r["chi_paper"])),
                "state": [float(v) for v in r["state"]],
                "period": r["period"],
                "period_days": float(system.to_days(r["period"])),
                "jacobi": r["jacobi"],
                "stability_index": stability_index(r["stability"]),
                "stability_indices": [float(v) for v in r["stability"]],
                "perilune_km": float(system.to_km(r["perilune"])),
                "periodicity_error": r["closure"],
                "shooting_segments": int(r["segments"]),
            }
        )
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    for i, r in enumerate(rows):
        print(f"member {i + 1} of {len(rows)} in {r['family']} (mu = {r['mu']})")
        print("  state [LU, VU]      " + " ".join(f"{v:+.15f}" for v in r["state"]))
        print(f"  period              {r['period']:.15f} TU = {r['period_days']:.6f} days")
        print(f"  Jacobi constant     {r['jacobi']:.15f}")
        print(
            f"  chi                 {r['chi_km']:,.3f} km (the paper's chi "
            f"{r['chi_paper_km']:,.3f} km)"
        )
        print(f"  stability index     {r['stability_index']:.6g} (JPL's convention)")
        print(f"  perilune radius     {r['perilune_km']:,.3f} km")
        if r["shooting_segments"] > 1:
            print(
                f"  periodicity error   {r['periodicity_error']:.2e} per arc "
                f"({r['shooting_segments']} arcs per half period: multiple shooting)"
            )
        else:
            print(f"  periodicity error   {r['periodicity_error']:.2e}")
    return 0


def _make_env(env_id: str, **kwargs):
    import gymnasium as gym

    from lunar_gym.envs import resolve_env_id

    full = resolve_env_id(env_id)
    try:
        return full, gym.make(full, **kwargs)
    except ParameterError as exc:  # an env argument keeps its name: it is not an NMPC flag
        raise ValueError(str(exc)) from exc


def make_policy(env, controller: str, **nmpc):
    """The policy named ``controller`` (one of :func:`controllers.specs.controller_names`) for
    ``env``: an NMPC strategy with keyword arguments of :class:`controllers.nmpc.FamilyNMPC` (None
    meaning its default), ``"zero"`` or a named controller (:data:`controllers.specs.NAMED`). A
    policy factory for campaigns is ``functools.partial(make_policy, controller=...)``."""
    name = check_choice(controller, "controller", controller_names())
    return policy_from_spec(name, env, **nmpc)


def _cmd_simulate(args) -> int:
    from lunar_gym.rollout import rollout

    render = {"render_mode": "rgb_array"} if args.video else {}
    env_id, env = _make_env(args.env, **render, **_env_kwargs(args))
    policy = make_policy(env, args.controller, **_nmpc_kwargs(args))
    if args.video:
        from lunar_gym.video import recording_to

        with recording_to(env, args.video) as recorder:
            r = rollout(recorder, policy, seed=args.seed)
    else:
        r = rollout(env, policy, seed=args.seed)
    summary = {
        "env": env_id,
        "controller": args.controller,
        "seed": args.seed,
        "revolutions": args.revs,
        "np": getattr(policy, "np_", None),
        "nc": getattr(policy, "nc", None),
        "substeps": getattr(policy, "substeps", None),
        "solver": getattr(policy, "solver", None),
        "past_nc": getattr(policy, "past_nc", None),
        "disturbance": env.unwrapped.config.disturbance
        if isinstance(env.unwrapped.config.disturbance, str)
        else "custom",
        **{k: v for k, v in r.summary.items() if k != "revolutions"},
        "revolutions_flown": r.summary["revolutions"],
    }
    if args.json:
        with open(args.json, "w") as f:
            json.dump(summary, f, indent=1)
    if args.plot:
        from lunar_gym.plotting import plot_episode

        plot_episode(
            {args.controller: r}, env.unwrapped.model, args.plot,
            title=f"{env_id}, {args.controller}, seed {args.seed}",
        )  # fmt: skip
    ok = "stayed in the tube" if r.success else f"ended early: {r.termination}"
    print(f"{env_id}  {args.controller}  seed {args.seed}: {ok}")
    if summary["np"] is not None:
        print(
            f"  NMPC Np {summary['np']}, Nc {summary['nc']}, N_T {summary['substeps']}, "
            f"{summary['solver']}, past Nc: {summary['past_nc']}"
        )
    print(f"  revolutions flown       {summary['revolutions_flown']:.2f} of {args.revs:g}")
    print(f"  dV total                {summary['dv_total_mps']:.3f} m/s")
    print(f"  dV per revolution       {summary['dv_per_rev_mps']:.3f} m/s")
    print(
        f"  distance mean / max     {summary['distance_mean_km']:.2f} / {summary['distance_max_km']:.2f} km"
    )
    print(f"  chi drift               {summary['chi_drift_km']:.1f} km")
    print(
        f"  solve time median / p95 {summary['solve_ms_median']:.3f} / {summary['solve_ms_p95']:.3f} ms"
    )
    print(f"  solver failures         {summary['solver_failures']}")
    print(
        f"  estimation error RMS    {summary['est_position_rms_km']:.3f} km, "
        f"{summary['est_velocity_rms_mps']:.4f} m/s"
    )
    if args.video:
        print(f"  video                   {args.video}")
    return 0


def _nmpc_kwargs(args) -> dict:
    return {
        "np_": args.np, "nc": args.nc, "substeps": args.substeps, "solver": args.solver,
        "past_nc": args.past_nc,
    }  # fmt: skip


def _revolutions(args) -> float:
    return check_number(args.revs, "revs", 0.0, lo_open=True)


def _key_values(items, flag: str) -> dict:
    """``KEY=VALUE`` items as a dict, each value read as JSON, else as a Python literal (``True``,
    ``None``), else kept as a string (:func:`lunar_gym.validation.parse_value`)."""
    kw = {}
    for item in items or []:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ParameterError(flag, item, "KEY=VALUE")
        kw[key] = parse_value(text)
    return kw


def _env_kwargs(args) -> dict:
    kw = {"revolutions": _revolutions(args)}
    if getattr(args, "disturbance", None) is not None:
        kw["disturbance"] = args.disturbance
    kw.update(_key_values(args.env_arg, "env_arg"))
    return kw


def _factory(controller: str, **nmpc):
    import functools

    return functools.partial(make_policy, controller=controller, **nmpc)


def _cmd_montecarlo(args) -> int:
    from lunar_gym.experiments import CampaignConfig, read_runs, run_campaign
    from lunar_gym.plotting import plot_campaign

    out = check_output_dir(args.out, "out")
    check_integer(args.runs, "runs", 1)
    check_integer(args.workers, "workers", 1)
    converge_km = check_number(args.converge_km, "converge_km", 0.0, lo_open=True)
    env_id, env = _make_env(args.env, **_env_kwargs(args))
    factory = _factory(args.controller, **_nmpc_kwargs(args))
    factory(env)  # fails fast on bad settings; builds and caches the solver once for the workers
    config = CampaignConfig(env_id, factory, _env_kwargs(args), converge_km, args.controller)
    summary = run_campaign(config, args.runs, out, seed0=args.seed, workers=args.workers,
                           scheduler=args.scheduler)  # fmt: skip
    rows = [r for r in read_runs(out / "runs.csv")
            if args.seed <= r["seed"] < args.seed + args.runs]  # fmt: skip
    plot_campaign(rows, summary, out / "histograms.png")
    print(f"{env_id}, {args.controller}: {summary['runs']} runs x {args.revs:g} revolutions "
          f"in {summary['wall_s']:.0f} s")  # fmt: skip
    frac = 100 * summary["start_fraction"]
    print(f"  success rate            {_with_ci(summary, 'success_rate', '{:.1f}', 100)}%")
    print(f"  dV per revolution       {_with_ci(summary, 'dv_per_rev_mps', '{:.3f}')} m/s")
    print(f"  distance mean           {_with_ci(summary, 'distance_mean_km', '{:.2f}')} km")
    if summary["runs_starting_inside"]:
        print(f"  starting inside {frac:.0f}% of the tube   {summary['runs_starting_inside']} runs, "
              f"{100 * summary['success_rate_starting_inside']:.1f}% in the tube")  # fmt: skip
    if summary["runs_starting_beyond"]:
        print(f"  starting beyond it      {summary['runs_starting_beyond']} runs, "
              f"{100 * summary['success_rate_starting_beyond']:.1f}% in the tube")  # fmt: skip
    print(f"  dV total median / p95   {summary['dv_total_mps_median']:.3f} / "
          f"{summary['dv_total_mps_p95']:.3f} m/s")  # fmt: skip
    print(f"  convergence             median {summary['convergence_days_median']:.2f}, p90 "
          f"{summary['convergence_days_p90']:.2f}, max {summary['convergence_days_max']:.2f} days; "
          f"{summary['never_converged_runs']} never (below {converge_km:g} km for a revolution)")  # fmt: skip
    print(f"  solve median / p99 / max  {summary['solve_ms_median']:.3f} / "
          f"{summary['solve_ms_p99']:.3f} / {summary['solve_ms_max']:.1f} ms per impulse")  # fmt: skip
    print(f"  results                 {args.out}/runs.csv, summary.json, histograms.png")
    print(_CI_NOTE)
    return 0


def _ranges(text: str, name: str) -> list[int]:
    """'2..10' or '2,4,6' -> integers >= 1 (``name``: the argument's, for the error)."""
    allowed = "a range of integers >= 1 such as 2..10 or a list such as 2,4,6"
    try:
        if ".." in text:
            lo, hi = (int(v) for v in text.split(".."))
            values = list(range(lo, hi + 1))
        else:
            values = [int(v) for v in text.split(",")]
    except ValueError:
        raise ParameterError(name, text, allowed) from None
    if not values or min(values) < 1:
        raise ParameterError(name, text, allowed)
    return values


def _cmd_sweep(args) -> int:
    import csv

    from lunar_gym.experiments import sweep
    from lunar_gym.plotting import plot_sweep

    out = check_output_dir(args.out, "out")
    nps, ncs = _ranges(args.np, "np"), _ranges(args.nc, "nc")
    if min(ncs) > max(nps):
        raise ValueError(f"no (Np, Nc) with Nc <= Np in --np {args.np} --nc {args.nc}")
    env_id, _ = _make_env(args.env)

    def factory_for(n_p, n_c):
        return _factory(args.controller, np_=n_p, nc=n_c, substeps=args.substeps,
                        solver=args.solver, past_nc=args.past_nc)  # fmt: skip

    kw = _env_kwargs(args)
    rows = sweep(
        env_id, factory_for, nps, ncs, kw.pop("revolutions"), seed=args.seed, env_kwargs=kw
    )
    out.mkdir(parents=True, exist_ok=True)
    with (out / "sweep.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    plot_sweep(rows, env_id, out / "sweep.png")
    print(f"{env_id}: {len(rows)} (Np, Nc) pairs, {args.revs:g} revolutions each")
    print(f"{'Np':>3} {'Nc':>3} {'|dV| per impulse m/s':>21} {'compute ms':>11} {'in tube':>8}")
    for r in rows:
        print(f"{r['np']:3d} {r['nc']:3d} {r['dv_per_impulse_mps']:21.4f} "
              f"{r['solve_ms_mean']:11.3f} {str(r['success']):>8}")  # fmt: skip
    best = min(
        (r for r in rows if r["success"]), key=lambda r: r["dv_per_impulse_mps"], default=None
    )
    if best is not None:
        print(f"least dV in the tube: Np {best['np']}, Nc {best['nc']}")
    print(f"results: {out}/sweep.csv, sweep.png")
    return 0


def _cmd_compare(args) -> int:
    import csv

    from lunar_gym.plotting import plot_episode
    from lunar_gym.rollout import rollout

    out = check_output_dir(args.out, "out")
    strategies = [v for v in args.strategies.split(",") if v]
    if not strategies:
        raise ParameterError("strategies", args.strategies, "a comma-separated list of strategies")
    for strategy in strategies:
        check_choice(strategy, "strategies", controller_names())
    env_id, env = _make_env(args.env, **_env_kwargs(args))
    policies = {st: make_policy(env, st, **_nmpc_kwargs(args)) for st in strategies}  # fail fast
    runs = {st: rollout(env, pol, seed=args.seed) for st, pol in policies.items()}
    out.mkdir(parents=True, exist_ok=True)
    keys = ["dv_total_mps", "dv_per_rev_mps", "distance_mean_km", "distance_max_km", "chi_drift_km",
            "solve_ms_median", "solve_ms_p95", "revolutions", "success"]  # fmt: skip
    with (out / "compare.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["strategy", *keys])
        for st, r in runs.items():
            w.writerow([st, *(r.summary[k] for k in keys)])
    plot_episode(runs, env.unwrapped.model, out / "compare.png",
                 title=f"{env_id}: {args.revs:g} revolutions, seed {args.seed}")  # fmt: skip
    print(f"{env_id}, seed {args.seed}, {args.revs:g} revolutions (same seed for every strategy)")
    print(f"{'strategy':21} {'dV m/s':>8} {'per rev':>8} {'mean km':>8} {'max km':>8} "
          f"{'chi drift km':>12} {'solve ms':>9} {'in tube':>8}")  # fmt: skip
    for st, r in runs.items():
        m = r.summary
        print(f"{st:21} {m['dv_total_mps']:8.2f} {m['dv_per_rev_mps']:8.3f} "
              f"{m['distance_mean_km']:8.1f} {m['distance_max_km']:8.1f} {m['chi_drift_km']:12.0f} "
              f"{m['solve_ms_median']:9.3f} {str(m['success']):>8}")  # fmt: skip
    print(f"results: {out}/compare.csv, compare.png")
    return 0


def _cmd_nav(args) -> int:
    from lunar_gym.plotting import plot_navigation
    from lunar_gym.rollout import rollout

    out = check_output_dir(args.out, "out")
    env_id, env = _make_env(args.env, **_env_kwargs(args))
    r = rollout(env, make_policy(env, args.controller, **_nmpc_kwargs(args)), seed=args.seed)
    out.mkdir(parents=True, exist_ok=True)
    plot_navigation(r, env.unwrapped.model, out / "nav.png",
                    title=f"{env_id}, {args.controller} with the EKF, seed {args.seed}")  # fmt: skip
    (out / "nav.json").write_text(json.dumps(r.summary, indent=1))
    m = r.summary
    print(f"{env_id}, {args.controller} with the EKF: in the tube {m['success']}, "
          f"dV {m['dv_total_mps']:.2f} m/s, estimation error RMS {m['est_position_rms_km']:.2f} km "
          f"and {m['est_velocity_rms_mps']:.4f} m/s")  # fmt: skip
    print(f"results: {out}/nav.png, nav.json")
    return 0


def _cmd_train(args) -> int:
    from controllers.rl import read_evaluations, train

    out = check_output_dir(args.out, "out")
    model = train(
        args.algo, args.env, out, steps=args.steps, minutes=args.minutes, n_envs=args.n_envs,
        seed=args.seed, env_kwargs=_env_kwargs(args),
        algo_kwargs=_key_values(args.algo_arg, "algo_arg"), residual=args.residual,
        residual_scale=args.residual_scale, eval_episodes=args.eval_episodes,
        eval_freq=args.eval_freq, threads=args.threads, tensorboard=args.tensorboard,
        observation={"floquet": args.floquet_observation, "frames": args.frames},
    )  # fmt: skip
    last = read_evaluations(out / "evaluations.csv")[-1]
    print(f"{args.algo}{' (residual on ' + args.residual + ')' if args.residual else ''} on {args.env}: "
          f"{model.num_timesteps} steps, {last['wall_s'] / 60:.1f} min; last evaluation "
          f"{100 * last['success_rate']:.0f}% in the tube, {last['dv_per_rev_mps']:.3f} m/s per "
          f"revolution; {out}/best.npz, best.zip, last.zip, evaluations.csv")  # fmt: skip
    return 0


def _cmd_tradeoff(args) -> int:
    from lunar_gym.experiments import add_floor, merge_tradeoff, tradeoff
    from lunar_gym.plotting import plot_tradeoff

    check_integer(args.episodes, "episodes", 1)
    out = check_output_dir(args.out, "out")
    env_kwargs = _env_kwargs(args)
    env_id, env = _make_env(args.env, **env_kwargs)
    strategies = [v for v in args.strategies.split(",") if v]
    weights = [check_number(float(v), "r", 0, lo_open=True) for v in args.r.split(",") if v]
    curves = {st: {r: make_policy(env, st, r=r) for r in weights} for st in strategies}
    knobs = {}
    if args.floquet_sweep:  # Floquet-mode control's curve: one knob swept, the others fixed
        knob, sep, values = args.floquet_sweep.partition("=")
        if not (sep and knob and values):
            raise ParameterError("--floquet-sweep", args.floquet_sweep, "KNOB=V1,V2,...")
        fixed = "".join(f",{item}" for item in args.floquet_arg or [])
        curves["floquet"] = {float(v): policy_from_spec(f"floquet,{knob}={v}{fixed}", env)
                             for v in values.split(",") if v}  # fmt: skip
        knobs["floquet"] = knob
    policies = {spec: policy_from_spec(spec, env) for spec in args.policy or []}
    others = []
    for item in args.with_result or []:
        label, _, path = item.rpartition("=")
        others.append((f", {label}" if label else "", json.loads(Path(path).read_text())))
    seeds = range(args.seed, args.seed + args.episodes)
    result = tradeoff(env, curves, policies, seeds, knobs)
    result.update({"env": env_id, "seeds": [seeds.start, seeds.stop - 1],
                   "env_kwargs": env_kwargs})  # fmt: skip
    for suffix, other in others:
        result = merge_tradeoff(result, other, suffix)
    if args.floor:
        from lunar_gym.floor import fuel_floor

        result = add_floor(result, fuel_floor(env))
    out.mkdir(parents=True, exist_ok=True)
    (out / "tradeoff.json").write_text(json.dumps(result, indent=1))
    plot_tradeoff(result, out / "tradeoff.png",
                  title=f"{env_id}: {args.episodes} episodes (seeds {args.seed}..)")  # fmt: skip
    print(f"{env_id}: {args.episodes} episodes per point, seeds {args.seed}..{seeds.stop - 1}")
    for version, level in result.get("floor", {}).get("dv_per_rev_mps", {}).items():
        print(f"fuel floor, {version}: {level:.3f} m/s per revolution (mean over the start range)")
    print(
        f"{'policy':34} {'success %':>17} {'dV/rev m/s':>21} {'mean km':>18}  ratio to the curves"
    )

    def ratios(r):
        return ", ".join(f"{k[9:]} {_with_ci(r, k, '{:.2f}')}" for k in r
                         if k.startswith("ratio_to_") and not k.endswith("_ci95"))  # fmt: skip

    for rows in result["curves"].values():
        for r in rows:
            print(f"{r['policy'][:34]:34} {_ci_cells(r)}  {ratios(r)}")
    for r in result["policies"]:
        print(f"{r['policy'][:34]:34} {_ci_cells(r)}  {ratios(r)}")
    print(_CI_NOTE)
    print(f"results: {out}/tradeoff.json, tradeoff.png")
    return 0


def _cmd_floor(args) -> int:
    from lunar_gym.floor import VERSIONS, fuel_floor

    versions = [check_choice(v, "versions", VERSIONS) for v in args.versions.split(",") if v]
    env_id, env = _make_env(args.env, **_key_values(args.env_arg, "env_arg"))
    result = {"env": env_id, **fuel_floor(env, args.chi_km, versions)}
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"{env_id} ({result['family']}): the fuel floor of the unstable Floquet mode, white "
          f"acceleration {result['white_psd_m2ps3']:.3g} m^2/s^3 per axis, "
          f"{result['impulses_per_rev']} decisions per revolution")  # fmt: skip
    head = "".join(f" {v + ' m/s/rev':>20}" for v in result["versions"])
    print(f"{'member':>6} {'chi km':>9} {'period d':>9} {'lambda_max':>11}{head}")
    for r in result["members"]:
        lam = "stable" if r["multiplier"] is None else f"{r['multiplier']:.4g}"
        cells = "".join(f" {r[v]['dv_per_rev_mps']:20.3f}" for v in result["versions"])
        print(f"{r['at']:>6} {r['chi_km']:9.0f} {r['period_days']:9.2f} {lam:>11}{cells}")
    if "start_mean" in result:
        m = result["start_mean"]
        cells = "".join(f" {m[v]['dv_per_rev_mps']:20.3f}" for v in result["versions"])
        span = f"{m['chi_km'][0]:,.0f}-{m['chi_km'][1]:,.0f} km"
        print(f"{'start':>6} {span:>31}{cells}  (mean over the episodes' starting range)")
    return 0


def _cmd_plot_training(args) -> int:
    from lunar_gym.plotting import plot_training

    runs = {}
    for item in args.runs:
        label, sep, path = item.rpartition("=")
        path = Path(path)
        csv_path = path / "evaluations.csv" if path.is_dir() else path
        if not csv_path.exists():
            raise ParameterError("RUN", str(path), "a training folder with evaluations.csv")
        if not sep:
            run = json.loads((csv_path.parent / "run.json").read_text())
            residual = run.get("residual")
            label = run["algo"] + (f" + {residual['base']}" if residual else "")
        runs.setdefault(label, []).append(csv_path)
    references = json.loads(Path(args.reference).read_text()) if args.reference else []
    plot_training(runs, args.out, references=references, title=args.title or "")
    print(
        f"learning curves of {sum(map(len, runs.values()))} runs in {len(runs)} groups: {args.out}"
    )
    return 0


def _cmd_distill(args) -> int:
    from controllers.rl import distill, distill_dataset

    out = check_output_dir(args.out, "out")
    if args.dataset is not None:  # behaviour cloning from recorded rollouts: no teacher
        hidden = tuple(_ranges(args.hidden, "hidden"))
        _, rep = distill_dataset(args.dataset, out, seed=args.seed, hidden=hidden)
        print(f"cloned {args.dataset}: {rep.samples} labelled states, loss {rep.train_loss:.3g}, "
              f"{rep.wall_s:.0f} s; {args.out}/distilled.npz")  # fmt: skip
        return 0
    factory = _factory(args.controller, **_nmpc_kwargs(args))
    hidden = tuple(_ranges(args.hidden, "hidden"))
    _, rep = distill(args.env, factory, out, iterations=args.iterations,
                     episodes=args.episodes, seed=args.seed, env_kwargs=_env_kwargs(args),
                     hidden=hidden)  # fmt: skip
    print(f"distilled {args.controller} on {args.env}: {rep.samples} labelled states, "
          f"{rep.iterations} DAgger iterations, loss {rep.train_loss:.3g}, {rep.wall_s:.0f} s; "
          f"{args.out}/distilled.npz")  # fmt: skip
    return 0


def _cmd_dataset(args) -> int:
    from lunar_gym.datasets import dataset_id, write_dataset

    check_integer(args.episodes, "episodes", 1)
    out = check_output_dir(args.out, "out")
    env_id, env = _make_env(args.env, **_env_kwargs(args))
    policy = policy_from_spec(args.policy, env, **_nmpc_kwargs(args))
    name = args.id or dataset_id(env_id, args.policy)
    seeds = range(args.seed, args.seed + args.episodes)
    data = write_dataset(env, policy, seeds, name, out=out, algorithm=args.policy)
    print(f"{name}: {data.total_episodes} episodes, {data.total_steps} steps of {args.policy} in "
          f"{env_id} (seeds {seeds.start}..{seeds.stop - 1}); {out / name}")  # fmt: skip
    print(f"  read it with MINARI_DATASETS_PATH={out} and minari.load_dataset({name!r})")
    return 0


def _cmd_evaluate(args) -> int:
    from lunar_gym.experiments import evaluate_policy

    check_integer(args.episodes, "episodes", 1)
    check_integer(args.video_episodes, "video_episodes", 1)
    render = {"render_mode": "rgb_array"} if args.video else {}
    env_id, env = _make_env(args.env, **render, **_env_kwargs(args))
    specs = args.policy or ["nmpc:fixed_chi", "zero"]
    policies = {spec: policy_from_spec(spec, env) for spec in specs}  # fail fast on every spec
    seeds = range(args.seed, args.seed + args.episodes)
    results, episodes = [], {}
    for spec, policy in policies.items():
        flown = env
        if args.video:  # the first episodes of each policy, DIR/POLICY-episode-K.mp4
            from lunar_gym import video

            flown = video.record(env, args.video, video.slug(spec), args.video_episodes)
        row, episodes[spec] = evaluate_policy(flown, policy, seeds, spec)
        if args.video:
            video.finish(flown)
        results.append(row)
    print(
        f"{env_id}: {args.episodes} episodes per policy, seeds {args.seed}..{args.seed + args.episodes - 1}"
    )
    print(f"{'policy':32} {'success %':>17} {'dV/rev m/s':>21} {'mean km':>18} {'max km':>8} "
          f"{'ms/action':>10}")  # fmt: skip
    for r in results:
        print(f"{r['policy'][:32]:32} {_ci_cells(r)} {r['distance_max_km']:8.1f} "
              f"{r['compute_ms_per_action']:10.4f}")  # fmt: skip
    print(_CI_NOTE)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    if args.plot:
        from lunar_gym.plotting import plot_evaluation

        plot_evaluation(episodes, args.plot, title=f"{env_id}: {args.episodes} episodes per policy")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The `lunar-gym` command's argument parser (the CLI reference is made from it): one
    subcommand per ``_add_*`` function below, in the order the help lists them."""
    p = argparse.ArgumentParser(prog="lunar-gym", description=__doc__.split("\n")[0])
    p.add_argument("-v", "--verbose", action="store_true", help="log progress at INFO level")
    sub = p.add_subparsers(dest="command", required=True)
    for add in (_add_families, _add_orbit, _add_simulate, _add_montecarlo, _add_sweep,
                _add_compare, _add_nav, _add_train, _add_tradeoff, _add_floor,
                _add_plot_training, _add_distill, _add_evaluate, _add_dataset):  # fmt: skip
        add(sub)
    return p


def _add_families(sub) -> None:
    f = sub.add_parser("families", help="the family catalogue")
    fsub = f.add_subparsers(dest="action", required=True)
    fl = fsub.add_parser("list", help="one row per family")
    fl.add_argument("--json", action="store_true", help="print JSON (one object per family)")
    fl.set_defaults(func=_cmd_families_list)
    fp = fsub.add_parser(
        "plot", help="a family's members, sub-manifolds, chi and nu (the paper's figures)"
    )
    fp.add_argument("family", metavar="FAMILY", choices=family_names())
    fp.add_argument("--members", type=int, default=36, help="members drawn (36)")
    fp.add_argument("--out", required=True, help="the figure (PNG)")
    fp.set_defaults(func=_cmd_families_plot)
    fb = fsub.add_parser("build", help="rebuild the catalogue (continuation, sampling, fits)")
    fb.add_argument(
        "--family",
        action="append",
        choices=family_names(),
        metavar="NAME",
        help="family to build (repeatable; default all)",
    )
    fb.add_argument("--mu", type=float, default=None, help="mass parameter (default 0.01215)")
    fb.add_argument("--out", default=None, help="output folder (default: the shipped data)")
    fb.add_argument(
        "--quiet", action="store_true", help="no progress bar (default: shown on a terminal)"
    )
    fb.set_defaults(func=_cmd_families_build)


def _add_orbit(sub) -> None:
    o = sub.add_parser(
        "orbit", help="members of a family with a given Jacobi constant, chi or period"
    )
    o.add_argument("family", metavar="FAMILY", help=f"one of {', '.join(family_names())}")
    g = o.add_mutually_exclusive_group(required=True)
    g.add_argument("--jacobi", type=float, help="Jacobi constant (nondimensional)")
    g.add_argument("--chi", type=float, help="chi, km (what it measures: `families list`)")
    g.add_argument("--period", type=float, help="period, TU")
    o.add_argument("--mu", type=float, default=None, help="mass parameter (default 0.01215)")
    o.add_argument(
        "--build",
        action="store_true",
        help="with --mu: build the family at that mu first if it is not built yet (a "
        "continuation and fits; cached). Without it only the shipped members are re-corrected",
    )
    o.add_argument("--json", action="store_true", help="print JSON (one object per member)")
    o.set_defaults(func=_cmd_orbit)


def _common(sp, horizons: bool = True) -> None:
    """The options of the commands that fly episodes: the env and its arguments, the NMPC's."""
    sp.add_argument("--env", default="lunar_gym/L2Halo-v0", help="registered env id")
    sp.add_argument("--revs", type=float, default=10.0, help="revolutions (10)")
    sp.add_argument("--seed", type=int, default=0, help="seed (the first, for campaigns)")
    sp.add_argument("--disturbance", default=None, help="paper, paper_biased, srp or none")
    sp.add_argument("--env-arg", action="append", metavar="KEY=VALUE",
                    help="another env argument, e.g. initial_position_sigma_km=10 (repeatable)")  # fmt: skip
    if horizons:
        sp.add_argument("--np", type=int, default=None, help="prediction horizon (by family)")
        sp.add_argument("--nc", type=int, default=None, help="control horizon (by family)")
    sp.add_argument("--substeps", type=int, default=None, help="NMPC RK4 substeps N_T")
    sp.add_argument("--solver", default=None,
                    help=f"{', '.join(SOLVERS)} (default {NMPCSettings.solver})")  # fmt: skip
    sp.add_argument("--past-nc", default=None,
                    help=f"{' or '.join(PAST_NC)} (default {NMPCSettings.past_nc})")  # fmt: skip


def _add_simulate(sub) -> None:
    sm = sub.add_parser("simulate", help="one closed-loop episode of a controller")
    _common(sm)
    sm.add_argument("--controller", default="fixed_chi", choices=controller_names())
    sm.add_argument("--plot", default=None, help="write a figure (PNG)")
    sm.add_argument("--json", default=None, help="write the summary as JSON")
    sm.add_argument("--video", default=None, metavar="MP4",
                    help="record the episode as a video (the video extra)")  # fmt: skip
    sm.set_defaults(func=_cmd_simulate)


def _add_montecarlo(sub) -> None:
    mc = sub.add_parser("montecarlo", help="one episode per seed, on processes or a Dask cluster")
    _common(mc)
    mc.add_argument("--controller", default="fixed_chi", choices=controller_names())
    mc.add_argument("--runs", type=int, default=500)
    g = mc.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="local processes")
    g.add_argument("--scheduler", default=None, help="dask.distributed scheduler address")
    mc.add_argument("--converge-km", type=float, default=20.0,
                    help="convergence: the first time from which the distance stays below this for a "
                         "revolution (20 km)")  # fmt: skip
    mc.add_argument("--out", required=True, help="output folder (a rerun resumes it)")
    mc.set_defaults(func=_cmd_montecarlo)


def _add_sweep(sub) -> None:
    sw = sub.add_parser("sweep", help="dV and compute time over prediction and control horizons")
    _common(sw, horizons=False)
    sw.add_argument("--controller", default="fixed_chi", choices=STRATEGIES)
    sw.add_argument("--np", default="2..10", help="prediction horizons, 2..10 or 2,4,6")
    sw.add_argument("--nc", default="1..5", help="control horizons, 1..5 or 1,2")
    sw.add_argument("--out", required=True, help="output folder")
    sw.set_defaults(func=_cmd_sweep)


def _add_compare(sub) -> None:
    cp = sub.add_parser("compare", help="the strategies on the same seed and disturbance")
    _common(cp)
    cp.add_argument("--strategies", default=",".join(STRATEGIES))
    cp.add_argument("--out", required=True, help="output folder")
    cp.set_defaults(func=_cmd_compare)


def _add_nav(sub) -> None:
    nv = sub.add_parser("nav", help="the NMPC with the EKF: estimation errors and 3-sigma bounds")
    _common(nv)
    nv.add_argument("--controller", default="fixed_chi", choices=STRATEGIES)
    nv.add_argument("--out", required=True, help="output folder")
    nv.set_defaults(func=_cmd_nav)


def _add_train(sub) -> None:
    tr = sub.add_parser("train", help="train a Stable-Baselines3 agent (the rl extra)")
    tr.add_argument("--algo", required=True, choices=ALGOS)
    tr.add_argument("--env", default="lunar_gym/L2Halo-v0")
    tr.add_argument("--steps", type=int, default=None,
                    help="environment steps in total (over resumes)")  # fmt: skip
    tr.add_argument("--minutes", type=float, default=None, help="wall-clock budget of this run")
    tr.add_argument("--out", required=True, help="output folder (a rerun resumes it)")
    tr.add_argument("--n-envs", type=int, default=None, help="parallel envs (default by algorithm)")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--revs", type=float, default=10.0, help="episode length (10)")
    tr.add_argument("--env-arg", action="append", metavar="KEY=VALUE",
                    help="an env argument for training and evaluation (repeatable)")  # fmt: skip
    tr.add_argument("--algo-arg", action="append", metavar="KEY=VALUE",
                    help="an algorithm argument over controllers/hyperparams.py (repeatable)")  # fmt: skip
    tr.add_argument("--residual", default=None, metavar="BASE",
                    help="learn a correction of this policy (e.g. nmpc:fixed_chi)")  # fmt: skip
    tr.add_argument("--residual-scale", type=float, default=DEFAULT_SCALE,
                    help=f"the correction's reach, in units of dv_max_mps ({DEFAULT_SCALE:g})")  # fmt: skip
    tr.add_argument("--floquet-observation", action="store_true",
                    help="the learner also sees the deviation's Floquet coordinates")  # fmt: skip
    tr.add_argument("--frames", type=int, default=1,
                    help="the learner sees its last K observations (1: memoryless)")  # fmt: skip
    tr.add_argument("--eval-episodes", type=int, default=10, help="held-out episodes (10)")
    tr.add_argument("--eval-freq", type=int, default=5_000, help="steps between evaluations")
    tr.add_argument("--threads", type=int, default=1, help="torch threads (1)")
    tr.add_argument("--tensorboard", default=None, help="TensorBoard log folder")
    tr.set_defaults(func=_cmd_train)


def _add_tradeoff(sub) -> None:
    to = sub.add_parser("tradeoff", help="dV against tracking accuracy: NMPC R swept, and policies")
    _common(to, horizons=False)
    to.add_argument("--strategies", default="fixed_chi", help="NMPC strategies swept (fixed_chi)")
    to.add_argument("--r", default="0.01,0.03,0.1,0.3,1,3", help="impulse weights R to sweep")
    to.add_argument("--episodes", type=int, default=20)
    to.add_argument("--policy", action="append", help="other policies placed against the curves")
    to.add_argument("--floquet-sweep", default=None, metavar="KNOB=V1,V2,...",
                    help="Floquet-mode control's curve, a knob swept: KNOB=V1,V2")  # fmt: skip
    to.add_argument("--floquet-arg", action="append", metavar="KEY=VALUE",
                    help="another argument of the Floquet curve's policies (repeated)")  # fmt: skip
    to.add_argument("--floor", action="store_true", help="add the fuel floor (lunar-gym floor)")
    to.add_argument("--with", dest="with_result", action="append", metavar="[LABEL=]FILE",
                    help="another tradeoff.json on the same env and seeds, its names followed by "
                         "LABEL (repeatable)")  # fmt: skip
    to.add_argument("--out", required=True, help="output folder")
    to.set_defaults(func=_cmd_tradeoff)


def _add_floor(sub) -> None:
    fo = sub.add_parser("floor", help="the fuel floor: least dV per revolution, unstable mode")
    fo.add_argument("--env", default="lunar_gym/L2Halo-v0", help="registered env id")
    fo.add_argument("--chi-km", type=float, default=None,
                    help="the member nearest this chi (km); default 10%%, 50%%, 90%% of its "
                         "range")  # fmt: skip
    fo.add_argument("--versions", default="continuous,grid,navigation",
                    help="of continuous, grid, navigation (the last: with an EKF)")  # fmt: skip
    fo.add_argument("--env-arg", action="append", metavar="KEY=VALUE",
                    help="an env argument, e.g. navigation=false (repeatable)")  # fmt: skip
    fo.add_argument("--json", action="store_true", help="print JSON")
    fo.set_defaults(func=_cmd_floor)


def _add_plot_training(sub) -> None:
    pt = sub.add_parser("plot-training", help="learning curves of training runs")
    pt.add_argument("runs", nargs="+", metavar="RUN",
                    help="training folder (or LABEL=folder); runs with one label are one curve")  # fmt: skip
    pt.add_argument("--reference", default=None,
                    help="an evaluate --json file whose policies are drawn as lines")  # fmt: skip
    pt.add_argument("--title", default=None)
    pt.add_argument("--out", required=True, help="the figure (PNG)")
    pt.set_defaults(func=_cmd_plot_training)


def _add_distill(sub) -> None:
    ds = sub.add_parser("distill", help="behaviour cloning with DAgger from the NMPC")
    _common(ds)
    ds.add_argument("--controller", default="fixed_chi", choices=STRATEGIES)
    ds.add_argument("--iterations", type=int, default=6)
    ds.add_argument("--episodes", type=int, default=10, help="episodes per DAgger iteration")
    ds.add_argument("--hidden", default="128,128", help="hidden layer widths (128,128)")
    ds.add_argument("--dataset", default=None, metavar="ID_OR_DIR",
                    help="clone the rollouts of a dataset (`lunar-gym dataset`; a Minari id or "
                         "folder) instead of running DAgger with the NMPC")  # fmt: skip
    ds.add_argument("--out", required=True)
    ds.set_defaults(func=_cmd_distill)


def _add_evaluate(sub) -> None:
    ev = sub.add_parser("evaluate", help="policies side by side on the same seeds")
    _common(ev, horizons=False)
    ev.add_argument("--episodes", type=int, default=10)
    ev.add_argument("--policy", action="append", help=f"{policy_forms()} (repeatable)")
    ev.add_argument("--json", default=None)
    ev.add_argument("--plot", default=None)
    ev.add_argument("--video", default=None, metavar="DIR",
                    help="record each policy's first episodes, DIR/POLICY-episode-K.mp4 (the video "
                         "extra)")  # fmt: skip
    ev.add_argument("--video-episodes", type=int, default=1,
                    help="episodes recorded per policy with --video (1)")  # fmt: skip
    ev.set_defaults(func=_cmd_evaluate)


def _add_dataset(sub) -> None:
    da = sub.add_parser("dataset", help="a policy's rollouts as a Minari dataset (the data extra)")
    _common(da)
    da.add_argument("--policy", default="nmpc:fixed_chi", help=f"{policy_forms()}")
    da.add_argument("--episodes", type=int, default=10, help="episodes, one per seed (10)")
    da.add_argument("--id", default=None,
                    help="the dataset's id (default lunar_gym/ENV/POLICY-v0)")  # fmt: skip
    da.add_argument("--out", required=True,
                    help="Minari's datasets folder to write into (MINARI_DATASETS_PATH)")  # fmt: skip
    da.set_defaults(func=_cmd_dataset)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        if getattr(args, "seed", None) is not None:  # every command with a seed
            check_integer(args.seed, "seed", 0)
        return args.func(args)
    except ParameterError as exc:  # named by the flag the user typed
        print(f"lunar-gym: error: {exc.renamed(FLAGS.get(exc.parameter, exc.parameter))}",
              file=sys.stderr)  # fmt: skip
        return 2
    except (ValueError, FileNotFoundError) as exc:
        print(f"lunar-gym: error: {exc}", file=sys.stderr)
        return 2
    except (RuntimeError, OSError) as exc:  # a correction or propagation failed; a file error
        print(f"lunar-gym: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
