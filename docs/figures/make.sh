#!/bin/bash
# The commands that made every figure and data file in docs/figures (run from the repository root,
# with the package installed: pip install -e ".[rl]"). Each stage can run alone:
#   docs/figures/make.sh families|fuel|montecarlo|sweeps|compare|nav|chi|presets|tradeoff|training|ship|learned|xac|gateway|gateway_srp_error|gateway_tradeoff|bicircular|bicircular_tradeoff|filter_model|gateway_operations|floor|learned_floquet|videos|docs
# x-axis-crossing control as flown is `xac` since issue 29; the stages made before it with the
# crossings fit (xac, gateway, gateway_srp_error, gateway_tradeoff, bicircular,
# bicircular_tradeoff) name that one, `xac_fit`, which gives their bits.
# The NMPC's default solver is RTI since issue 13; the stages whose data were made with the full
# Gauss-Newton solve before that (sweeps, compare, nav, tradeoff, training, learned) name it.
# The env's filter propagates its covariance over 4 RK4 substeps at a time since issue 13
# (filter_covariance_stride, the state unchanged); the stages whose data were made with the
# covariance over every substep before that (all but fuel, montecarlo, presets and chi; the
# Gateway and bicircular stages have no filter) pass ${OLD_FILTER[@]}, which gives those bits.
# The training stage writes its runs under runs/ (minutes of wall clock each, see the README); ship
# copies the chosen runs' networks into controllers/policies/ (see its manifest.json).
set -euo pipefail
F=docs/figures
R=${RUNS:-runs}
stage=${1:-all}
want() { [[ $stage == all || $stage == "$1" ]]; }
OLD_FILTER=(--env-arg filter_covariance_stride=1)
# tradeoff_pair ENV NAME R...: dV against distance on ENV, x-axis-crossing control and the baseline
# NMPC at each weight R, 10 seeds of a year, with the scenario's OD errors (NAME) and with the
# estimate exact (NAME_exact), the two in parallel; their data and plots into docs/figures
tradeoff_pair() {
  local env=$1 name=$2 r
  shift 2
  local P=(--policy xac_fit)
  for r in "$@"; do P+=(--policy "baseline,r_km_per_mps=$r"); done
  lunar-gym tradeoff --env "$env" --revs 56 --strategies "" --episodes 10 "${P[@]}" \
    --out "$R/$name" &
  lunar-gym tradeoff --env "$env" --revs 56 --strategies "" --episodes 10 \
    --env-arg od_position_sigma_km=0 --env-arg od_velocity_sigma_mps=0 "${P[@]}" \
    --out "$R/${name}_exact" &
  wait
  for v in "$name" "${name}_exact"; do
    cp "$R/$v/tradeoff.json" "$F/$v.json"
    cp "$R/$v/tradeoff.png" "$F/$v.png"
  done
}

if want families; then
  for f in L1_lyapunov L2_lyapunov L1_halo_south L2_halo_south L1_nrho_south L2_nrho_south; do
    lunar-gym families plot "$f" --out "$F/family_$f.png"
  done
fi
if want fuel; then
  python benchmarks/nmpc_fuel.py --disturbances paper --past-nc hold --bases default,paper \
    --json "$F/fuel_paper.json" | tee "$F/fuel_paper.txt"
  python benchmarks/nmpc_fuel.py --disturbances paper_biased --past-nc hold \
    --json "$F/fuel_paper_biased.json" | tee "$F/fuel_paper_biased.txt"
  # the full Gauss-Newton solve (the default before RTI) on the same seeds, for the RTI table
  python benchmarks/nmpc_fuel.py --disturbances paper --past-nc hold --solver gauss_newton \
    --strategies fixed_chi,reference_trajectory --json "$F/fuel_paper_gn.json" \
    | tee "$F/fuel_paper_gn.txt"
  python benchmarks/nmpc_fuel.py --disturbances paper --past-nc hold --solver rti_split \
    --strategies fixed_chi,reference_trajectory --json "$F/fuel_paper_rti_split.json" \
    | tee "$F/fuel_paper_rti_split.txt"
fi
if want montecarlo; then
  # one worker: the solve-time percentiles are the solver's, not a second process's on 2 cores
  lunar-gym montecarlo --env lunar_gym/L2Halo-v0 --runs 500 --revs 10 --workers 1 --out "$R/mc"
  lunar-gym montecarlo --env lunar_gym/L2Halo-v0 --runs 500 --revs 10 --workers 1 \
    --env-arg initial_position_sigma_km=30 --env-arg initial_velocity_sigma_mps=0.1 --out "$R/mc_far"
  cp "$R/mc/summary.json" "$F/montecarlo_L2Halo_summary.json"
  cp "$R/mc/histograms.png" "$F/montecarlo_L2Halo_hist.png"
  cp "$R/mc_far/summary.json" "$F/montecarlo_L2Halo_far_summary.json"
  cp "$R/mc_far/histograms.png" "$F/montecarlo_L2Halo_far_hist.png"
  lunar-gym montecarlo --env lunar_gym/L2Halo-v0 --runs 500 --revs 10 --workers 1 \
    --solver gauss_newton --env-arg initial_position_sigma_km=30 \
    --env-arg initial_velocity_sigma_mps=0.1 --out "$R/mc_far_gn"
  cp "$R/mc_far_gn/summary.json" "$F/montecarlo_L2Halo_far_gn_summary.json"
  lunar-gym montecarlo --env lunar_gym/L2Halo-v0 --runs 500 --revs 10 --workers 1 \
    --solver rti_split --env-arg initial_position_sigma_km=30 \
    --env-arg initial_velocity_sigma_mps=0.1 --out "$R/mc_far_split"
  cp "$R/mc_far_split/summary.json" "$F/montecarlo_L2Halo_far_split_summary.json"
fi
if want sweeps; then
  for e in L1Lyapunov L2Lyapunov L1Halo L2Halo L1NRHO L2NRHO; do
    lunar-gym sweep "${OLD_FILTER[@]}" --env "lunar_gym/$e-v0" --np 2..10 --nc 1..5 --revs 10 --solver gauss_newton --out "$R/sweep_$e"
    cp "$R/sweep_$e/sweep.csv" "$F/sweep_$e.csv"
    cp "$R/sweep_$e/sweep.png" "$F/sweep_$e.png"
  done
fi
if want compare; then
  for d in paper paper_biased; do
    lunar-gym compare "${OLD_FILTER[@]}" --env lunar_gym/L2Halo-v0 --revs 100 --disturbance $d --solver gauss_newton --out "$R/compare_L2Halo_$d"
    lunar-gym compare "${OLD_FILTER[@]}" --env lunar_gym/L2NRHO-v0 --revs 20 --disturbance $d --solver gauss_newton --out "$R/compare_L2NRHO_$d"
  done
  lunar-gym compare "${OLD_FILTER[@]}" --env lunar_gym/L2Lyapunov-v0 --revs 10 --solver gauss_newton --out "$R/compare_L2Lyapunov_paper"
  for c in L2Halo_paper L2Halo_paper_biased L2NRHO_paper L2NRHO_paper_biased L2Lyapunov_paper; do
    cp "$R/compare_$c/compare.csv" "$F/compare_$c.csv"
    cp "$R/compare_$c/compare.png" "$F/compare_$c.png"
  done
fi
if want nav; then
  lunar-gym nav "${OLD_FILTER[@]}" --env lunar_gym/L2Halo-v0 --revs 10 --solver gauss_newton --out "$R/nav"
  cp "$R/nav/nav.png" "$F/nav_L2Halo.png"
  cp "$R/nav/nav.json" "$F/nav_L2Halo.json"
fi
if want chi; then
  python benchmarks/chi_anchor.py --env L2Halo-v0 --seeds 10 --json "$F/chi_anchor_L2Halo.json" \
    --plot "$F/chi_anchor_L2Halo.png" | tee "$F/chi_anchor_L2Halo.txt"
fi
if want presets; then
  python benchmarks/presets.py --json "$F/presets.json" | tee "$F/presets.txt"
fi
if want tradeoff; then
  lunar-gym tradeoff "${OLD_FILTER[@]}" --env lunar_gym/L2Halo-v0 --episodes 10 --seed 1000 \
    --strategies fixed_chi,variable_chi,fixed_orbit,reference_trajectory --solver gauss_newton --out "$R/strategies_L2Halo"
  cp "$R/strategies_L2Halo/tradeoff.json" "$F/strategies_L2Halo.json"
  cp "$R/strategies_L2Halo/tradeoff.png" "$F/strategies_L2Halo.png"
fi
if want xac; then
  # x-axis-crossing control against the NMPC's R curve on the same held-out seeds, L2 NRHO, SRP
  # with eclipses (5.9e-8 m/s^2, against the paper white noise's 2.7e-6 m/s^2 per axis)
  lunar-gym tradeoff "${OLD_FILTER[@]}" --env lunar_gym/L2NRHO-v0 --episodes 20 --seed 1000 --disturbance srp \
    --r 0.01,0.1,1,10,100 --policy xac_fit --out "$R/xac_L2NRHO_srp"
  cp "$R/xac_L2NRHO_srp/tradeoff.json" "$F/xac_L2NRHO_srp.json"
  cp "$R/xac_L2NRHO_srp/tradeoff.png" "$F/xac_L2NRHO_srp.png"
  # its horizon: revolutions of crossings targeted
  lunar-gym evaluate "${OLD_FILTER[@]}" --env lunar_gym/L2NRHO-v0 --episodes 20 --seed 1000 --disturbance srp \
    --policy xac_fit,revs_ahead=1 --policy xac_fit,revs_ahead=2 --policy xac_fit,revs_ahead=3 \
    --policy xac_fit,revs_ahead=4 --policy xac_fit,revs_ahead=6 --policy xac_fit,revs_ahead=8 \
    --json "$F/xac_revs_L2NRHO_srp.json"
fi
if want training; then
  # from scratch on L2Halo-v0, 10 minutes each: PPO (the shipped algorithm) on three seeds, SAC on
  # two, TD3 on one; PPO on the NRHO and the Lyapunov orbit (15 minutes); residual PPO on the NMPC
  # with R = 1 (10 minutes per env); the distilled NMPC. Two trainings ran at a time (2 cores).
  for s in 0 1 2; do
    lunar-gym train "${OLD_FILTER[@]}" --algo ppo --env lunar_gym/L2Halo-v0 --minutes 10 --seed $s --out "$R/ppo_L2Halo_s$s"
  done
  for s in 0 1; do
    lunar-gym train "${OLD_FILTER[@]}" --algo sac --env lunar_gym/L2Halo-v0 --minutes 10 --seed $s --out "$R/sac_L2Halo_s$s"
  done
  lunar-gym train "${OLD_FILTER[@]}" --algo td3 --env lunar_gym/L2Halo-v0 --minutes 10 --seed 0 --out "$R/td3_L2Halo_s0"
  for e in L2NRHO L1Lyapunov; do
    lunar-gym train "${OLD_FILTER[@]}" --algo ppo --env "lunar_gym/$e-v0" --minutes 15 --seed 0 --out "$R/ppo_${e}_s0"
  done
  for e in L2Halo L2NRHO L1Lyapunov; do
    lunar-gym train "${OLD_FILTER[@]}" --algo ppo --env "lunar_gym/$e-v0" --minutes 10 --seed 0 \
      --residual nmpc:fixed_chi,r=1,solver=gauss_newton --env-arg distance_scale_km=20 --env-arg dv_scale_mps=0.1 \
      --out "$R/res_${e}_s0"
  done
  lunar-gym distill "${OLD_FILTER[@]}" --env lunar_gym/L2Halo-v0 --solver gauss_newton --out "$R/distill_L2Halo"
fi
if want ship; then
  # the shipped policies: the from-scratch run and the residual run chosen per env (the README's
  # learned-comparators section says why: per env the from-scratch run of the shipped algorithm
  # with the best held-out training return), their best.npz copied with a manifest entry
  python - "$R" <<'PY'
import json, shutil, sys
from pathlib import Path
runs, out = Path(sys.argv[1]), Path("controllers/policies")
chosen = {
    "lunar_gym/L2Halo-v0": {"scratch": "ppo_L2Halo_s2", "residual": "res_L2Halo_s0"},
    "lunar_gym/L2NRHO-v0": {"scratch": "ppo_L2NRHO_s0", "residual": "res_L2NRHO_s0"},
    "lunar_gym/L1Lyapunov-v0": {"scratch": "ppo_L1Lyapunov_s0", "residual": "res_L1Lyapunov_s0"},
}
out.mkdir(exist_ok=True)
manifest = {}
for env_id, kinds in chosen.items():
    for kind, run in kinds.items():
        meta = json.loads((runs / run / "run.json").read_text())
        name = f"{env_id.split('/')[1].removesuffix('-v0')}_{kind}.npz"
        shutil.copy(runs / run / "best.npz", out / name)
        manifest.setdefault(env_id, {})[kind] = {
            "file": name, "algo": meta["algo"], "seed": meta["seed"], "steps": meta["steps"],
            "wall_s": round(meta["wall_s"]), "residual": meta["residual"],
            "env_kwargs": meta["env_kwargs"], "run": run,
        }
(out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
PY
fi
if want learned; then
  # the evaluation table, the trade-off against the NMPC's R curve and the learning curves, on the
  # held-out seeds 1000-1019 (training evaluates on seeds from 1,000,000)
  for e in L2Halo L2NRHO L1Lyapunov; do
    extra=()
    [[ $e == L2Halo ]] && extra=(--policy "$R/distill_L2Halo/distilled.npz" \
      --policy "$R/sac_L2Halo_s0/best.npz" --policy "$R/td3_L2Halo_s0/best.npz")
    lunar-gym evaluate "${OLD_FILTER[@]}" --env "lunar_gym/$e-v0" --episodes 20 --seed 1000 --solver gauss_newton --policy nmpc:fixed_chi \
      --policy pretrained --policy pretrained:residual "${extra[@]}" --json "$F/evaluate_$e.json"
    lunar-gym tradeoff "${OLD_FILTER[@]}" --env "lunar_gym/$e-v0" --episodes 20 --seed 1000 --solver gauss_newton --r 0.01,0.03,0.1,0.3,1,3 \
      --policy pretrained --policy pretrained:residual "${extra[@]}" --out "$R/tradeoff_$e"
    cp "$R/tradeoff_$e/tradeoff.json" "$F/tradeoff_$e.json"
    cp "$R/tradeoff_$e/tradeoff.png" "$F/tradeoff_$e.png"
  done
  lunar-gym plot-training PPO="$R/ppo_L2Halo_s0" PPO="$R/ppo_L2Halo_s1" PPO="$R/ppo_L2Halo_s2" \
    SAC="$R/sac_L2Halo_s0" SAC="$R/sac_L2Halo_s1" TD3="$R/td3_L2Halo_s0" \
    "residual PPO"="$R/res_L2Halo_s0" \
    --reference "$F/evaluate_L2Halo.json" --title L2Halo-v0 --out "$F/training_L2Halo.png"
  for e in L2NRHO L1Lyapunov; do
    lunar-gym plot-training PPO="$R/ppo_${e}_s0" "residual PPO"="$R/res_${e}_s0" \
      --reference "$F/evaluate_$e.json" --title "$e-v0" --out "$F/training_$e.png"
  done
fi
if want gateway; then
  # a year (56 revolutions) in the ephemeris world, the NMPC about the baseline and x-axis-crossing
  # control on the same 100 seeds (one worker each: the two campaigns share the two cores)
  for c in baseline xac; do
    k=$c; [[ $c == xac ]] && k=xac_fit
    lunar-gym montecarlo --env lunar_gym/GatewayNRHO-v0 --controller "$k" --runs 100 --revs 56 \
      --seed 0 --workers 1 --out "$R/gateway_$c" &
  done
  wait
  for c in baseline xac; do
    k=$c; [[ $c == xac ]] && k=xac_fit
    cp "$R/gateway_$c/summary.json" "$F/gateway_${c}_summary.json"
    cp "$R/gateway_$c/runs.csv" "$F/gateway_${c}_runs.csv"
    cp "$R/gateway_$c/histograms.png" "$F/gateway_${c}_hist.png"
    # the same without orbit-determination errors (the estimate exact), 20 seeds
    lunar-gym montecarlo --env lunar_gym/GatewayNRHO-v0 --controller "$k" --runs 20 --revs 56 \
      --seed 0 --workers 2 --env-arg od_position_sigma_km=0 --env-arg od_velocity_sigma_mps=0 \
      --out "$R/gateway_${c}_exact"
    cp "$R/gateway_${c}_exact/summary.json" "$F/gateway_${c}_exact_summary.json"
    cp "$R/gateway_${c}_exact/runs.csv" "$F/gateway_${c}_exact_runs.csv"
  done
fi
if want bicircular; then
  # the Gateway scenario in the bicircular model, about the 9:2 NRHO's periodic orbit there: the
  # same campaigns (100 seeds each, then 20 with the estimate exact)
  for c in baseline xac; do
    k=$c; [[ $c == xac ]] && k=xac_fit
    lunar-gym montecarlo --env lunar_gym/BicircularNRHO-v0 --controller "$k" --runs 100 \
      --revs 56 --seed 0 --workers 1 --out "$R/bicircular_$c" &
  done
  wait
  for c in baseline xac; do
    k=$c; [[ $c == xac ]] && k=xac_fit
    cp "$R/bicircular_$c/summary.json" "$F/bicircular_${c}_summary.json"
    cp "$R/bicircular_$c/runs.csv" "$F/bicircular_${c}_runs.csv"
    lunar-gym montecarlo --env lunar_gym/BicircularNRHO-v0 --controller "$k" --runs 20 \
      --revs 56 --seed 0 --workers 2 --env-arg od_position_sigma_km=0 \
      --env-arg od_velocity_sigma_mps=0 --out "$R/bicircular_${c}_exact"
    cp "$R/bicircular_${c}_exact/summary.json" "$F/bicircular_${c}_exact_summary.json"
    cp "$R/bicircular_${c}_exact/runs.csv" "$F/bicircular_${c}_exact_runs.csv"
  done
fi
if want bicircular_tradeoff; then
  # dV against distance in the bicircular world, as gateway_tradeoff (R 10,000 left out: it lost
  # every run there)
  tradeoff_pair lunar_gym/BicircularNRHO-v0 bicircular_tradeoff 100 300 600 1000 3000
fi
if want filter_model; then
  # the NMPC with the EKF on the L2 NRHO, the filter's RK4 model (200 substeps) against the
  # adaptive one (filter_model=dopri), the same 20 seeds
  for m in rk4 dopri; do
    lunar-gym montecarlo "${OLD_FILTER[@]}" --env lunar_gym/L2NRHO-v0 --runs 20 --revs 10 --seed 0 --workers 1 \
      --env-arg filter_model=$m --out "$R/filter_model_L2NRHO_$m" &
  done
  wait
  for m in rk4 dopri; do
    cp "$R/filter_model_L2NRHO_$m/runs.csv" "$F/filter_model_L2NRHO_${m}_runs.csv"
    cp "$R/filter_model_L2NRHO_$m/summary.json" "$F/filter_model_L2NRHO_${m}_summary.json"
  done
fi
if want gateway_srp_error; then
  # an SRP modelling error: the truth's SRP 10% stronger than the baseline's and the controllers'
  for c in baseline xac; do
    k=$c; [[ $c == xac ]] && k=xac_fit
    lunar-gym montecarlo --env lunar_gym/GatewayNRHO-v0 --controller "$k" --runs 20 --revs 56 \
      --seed 0 --workers 1 --env-arg srp_error_fraction=0.1 --out "$R/gateway_${c}_srp10" &
  done
  wait
  for c in baseline xac; do
    cp "$R/gateway_${c}_srp10/summary.json" "$F/gateway_${c}_srp10_summary.json"
    cp "$R/gateway_${c}_srp10/runs.csv" "$F/gateway_${c}_srp10_runs.csv"
  done
fi
if want gateway_tradeoff; then
  # dV against distance: the NMPC's R swept and x-axis-crossing control, 10 seeds of a year, with
  # the scenario's OD errors and with the estimate exact (the two in parallel)
  tradeoff_pair lunar_gym/GatewayNRHO-v0 gateway_tradeoff 100 300 600 1000 3000 10000
fi
if want gateway_operations; then
  # GatewayNRHO-v1 (ground tracking, one maneuver per revolution at apolune): a year per run,
  # x-axis-crossing control as flown and the NMPC at that cadence on the same 100 seeds, one
  # worker at a time; the runs.csv files are the data of docs/gateway_operations.md
  # (python docs/figures/operations.py tables)
  for c in xac baseline; do
    lunar-gym montecarlo --env lunar_gym/GatewayNRHO-v1 --controller "$c" --runs 100 --revs 56 \
      --seed 0 --workers 1 --out "$R/ops_$c"
    cp "$R/ops_$c/runs.csv" "$F/ops_${c}_runs.csv"
    cp "$R/ops_$c/summary.json" "$F/ops_${c}_summary.json"
  done
  O=(python docs/figures/operations.py sweep --out-root "$R")
  # the independent-error model instead of the filter: 1 km and 1 cm/s 3 sigma (10 seeds), then
  # 1 sigma (5 seeds)
  for c in xac baseline; do
    "${O[@]}" "${c}_ind3s" "$c" --runs 10 --env-arg tracking=null \
      --env-arg od_position_sigma_km=0.33333 --env-arg od_velocity_sigma_mps=0.0033333
  done
  for c in xac baseline; do
    "${O[@]}" "${c}_ind1s" "$c" --runs 5 --env-arg tracking=null \
      --env-arg od_position_sigma_km=1.0 --env-arg od_velocity_sigma_mps=0.01
  done
  # dV against deviation, 5 seeds: the NMPC's R; x-axis-crossing control's horizon and skip
  for r in 100 3000; do "${O[@]}" "sweep_baseline_r$r" "baseline,r_km_per_mps=$r" --runs 5; done
  for n in 4.5 8.5; do "${O[@]}" "sweep_xac_n$n" "xac,revs_ahead=$n" --runs 5; done
  for m in 0.001 0.02; do "${O[@]}" "sweep_xac_min$m" "xac,min_dv_mps=$m" --runs 5; done
  # the 20-decision NMPC as a comparison row (20 seeds; the cut-off 4 h, inside its 7.8-h interval)
  "${O[@]}" baseline20 baseline --runs 20 --env-arg impulses_per_rev=20 \
    --env-arg 'tracking={"cutoff_hours": 4.0}'
fi
if want floor; then
  # the fuel floor of the seven family envs (docs/floor.md); Floquet-mode control's ways of holding
  # the centre on tuning seeds (2000-2019); then Floquet-mode control, its deadband swept, against
  # the NMPC's R curve on the held-out seeds 1000-1019 with the EKF, the floor as lines, and both
  # flown again with the navigation off (the true state); last, the learned stage's three figures
  # again with the Floquet curve, the floor and the navigation-off rows beside their NMPC curve
  # and learned policies (their data, made with the covariance over every substep, read back from
  # the learned stage's tradeoff_*.json; the navigation-off rows need no filter, and their NMPC
  # runs the default RTI solver)
  for e in FamilyKeeping L1Lyapunov L2Lyapunov L1Halo L2Halo L1NRHO L2NRHO; do
    lunar-gym floor --env "lunar_gym/$e-v0" --json > "$F/floor_$e.json"
  done
  for nav in true false; do
    lunar-gym evaluate --env lunar_gym/L2Halo-v0 --episodes 20 --seed 2000 \
      --env-arg navigation=$nav --policy floquet,centre=none --policy floquet,centre=impulse \
      --policy floquet --policy floquet,target_fraction=1 \
      --json "$F/floquet_centre_L2Halo_nav_$nav.json"
  done
  DB=deadband_mps=0.02,0.03,0.04,0.05,0.06
  RS=0.01,0.03,0.1,0.3,1,3,10,30  # the learned stage's R and two beyond, for distances to overlap
  for e in L2Halo L1Halo L1Lyapunov L2Lyapunov L2NRHO; do
    lunar-gym tradeoff --env "lunar_gym/$e-v0" --episodes 20 --seed 1000 --r "$RS" \
      --env-arg navigation=false --floquet-sweep "$DB" --out "$R/floquet_${e}_off"
  done
  for e in L2Halo L1Halo L1Lyapunov L2Lyapunov; do
    lunar-gym tradeoff --env "lunar_gym/$e-v0" --episodes 20 --seed 1000 --r "$RS" \
      --floquet-sweep "$DB" --floor --with "navigation off=$R/floquet_${e}_off/tradeoff.json" \
      --out "$R/floquet_$e"
    cp "$R/floquet_$e/tradeoff.json" "$F/floquet_$e.json"
    cp "$R/floquet_$e/tradeoff.png" "$F/floquet_$e.png"
  done
  for e in L2Halo L2NRHO L1Lyapunov; do
    lunar-gym tradeoff "${OLD_FILTER[@]}" --env "lunar_gym/$e-v0" --episodes 20 --seed 1000 \
      --strategies "" --floquet-sweep "$DB" --floor --with "$F/tradeoff_$e.json" \
      --with "navigation off=$R/floquet_${e}_off/tradeoff.json" --out "$R/learned_floor_$e"
    cp "$R/learned_floor_$e/tradeoff.json" "$F/tradeoff_floor_$e.json"
    cp "$R/learned_floor_$e/tradeoff.png" "$F/tradeoff_$e.png"
  done
fi
if want learned_floquet; then
  # issue 30, as far as it ran: residual PPO on Floquet-mode control (its default deadband,
  # 0.04 m/s), the learner seeing the deviation's Floquet coordinates (--floquet-observation),
  # memoryless and with its last 4 observations (--frames 4), on L2Halo-v0, 10 minutes x seeds
  # 0-2 each; the two runs of a seed side by side (both cores, the same load for both: the
  # budgets are wall clock, the steps reached are in learned_runs.json). The reward weighs fuel
  # against distance near the slope of Floquet-mode control's curve (distance_scale_km=50,
  # dv_scale_mps=0.1). Then every run's best network on the held-out seeds 1000-1019 against the
  # NMPC's and Floquet-mode control's curves of the floor stage (floquet_L2Halo.json: the same
  # env and seeds) and the floor; the same for one memoryless run on L1Lyapunov-v0 and
  # L2NRHO-v0. Not run (docs/results/learned.md says so): the 30-minute budgets, more seeds on
  # those two envs, a residual without the coordinates.
  RW=(--env-arg distance_scale_km=50 --env-arg dv_scale_mps=0.1)
  FQ=(--residual floquet --floquet-observation)
  P=()
  for s in 0 1 2; do
    lunar-gym train --algo ppo --env lunar_gym/L2Halo-v0 --minutes 10 --seed $s "${FQ[@]}" \
      "${RW[@]}" --out "$R/resfq_L2Halo_s$s" &
    lunar-gym train --algo ppo --env lunar_gym/L2Halo-v0 --minutes 10 --seed $s "${FQ[@]}" \
      --frames 4 "${RW[@]}" --out "$R/resfs_L2Halo_s$s" &
    wait
    P+=(--policy "$R/resfq_L2Halo_s$s/best.npz" --policy "$R/resfs_L2Halo_s$s/best.npz")
  done
  # the memoryless learner on L1Lyapunov-v0 (Floquet-mode control's default deadband) and
  # L2NRHO-v0 (deadband 0.02, its one that keeps 20 of 20; the learned stage's filter, as the
  # curves it is held against), 10 minutes, training seed 0, one after the other
  lunar-gym train --algo ppo --env lunar_gym/L1Lyapunov-v0 --minutes 10 --seed 0 \
    --residual floquet --floquet-observation "${RW[@]}" --out "$R/resfq_L1Lyapunov_s0"
  lunar-gym train --algo ppo --env lunar_gym/L2NRHO-v0 --minutes 10 --seed 0 \
    --residual floquet,deadband_mps=0.02 --floquet-observation "${RW[@]}" "${OLD_FILTER[@]}" \
    --out "$R/resfq_L2NRHO_s0"
  python docs/figures/learned.py collect "$R" --out "$F/learned_runs.json"
  lunar-gym tradeoff --env lunar_gym/L1Lyapunov-v0 --episodes 20 --seed 1000 --strategies "" \
    --policy floquet --policy pretrained --policy pretrained:residual \
    --policy "$R/resfq_L1Lyapunov_s0/best.npz" --floor --with "$F/floquet_L1Lyapunov.json" \
    --out "$R/learned_floquet_L1Lyapunov"
  lunar-gym tradeoff "${OLD_FILTER[@]}" --env lunar_gym/L2NRHO-v0 --episodes 20 --seed 1000 \
    --strategies "" --policy "$R/resfq_L2NRHO_s0/best.npz" --floor \
    --with "$F/tradeoff_floor_L2NRHO.json" --out "$R/learned_floquet_L2NRHO"
  for e in L1Lyapunov L2NRHO; do
    cp "$R/learned_floquet_$e/tradeoff.json" "$F/learned_floquet_$e.json"
  done
  lunar-gym tradeoff --env lunar_gym/L2Halo-v0 --episodes 20 --seed 1000 --strategies "" \
    --policy floquet --policy pretrained --policy pretrained:residual "${P[@]}" --floor \
    --with "$F/floquet_L2Halo.json" --out "$R/learned_floquet_L2Halo"
  cp "$R/learned_floquet_L2Halo/tradeoff.json" "$F/learned_floquet_L2Halo.json"
  cp "$R/learned_floquet_L2Halo/tradeoff.png" "$F/learned_floquet_L2Halo.png"
  python -c "import json, sys; d = json.load(open(sys.argv[1])); json.dump([r for r in
d['policies'] if r['policy'] in ('floquet', 'pretrained:residual')], open(sys.argv[2], 'w'))" \
    "$F/learned_floquet_L2Halo.json" "$R/learned_floquet_refs.json"
  lunar-gym plot-training memoryless="$R/resfq_L2Halo_s0" memoryless="$R/resfq_L2Halo_s1" \
    memoryless="$R/resfq_L2Halo_s2" "4 frames"="$R/resfs_L2Halo_s0" \
    "4 frames"="$R/resfs_L2Halo_s1" "4 frames"="$R/resfs_L2Halo_s2" \
    --reference "$R/learned_floquet_refs.json" \
    --title "L2Halo-v0: residual PPO on Floquet-mode control, 10 minutes" \
    --out "$F/training_floquet_L2Halo.png"
fi
if want videos; then
  # the env pages' animations (docs/conf.py embeds docs/figures/videos/ID.mp4 when it exists):
  # each registered id flown by the NMPC for a few revolutions, rendered at the env's 10 frames a
  # second (the video extra); the family envs by fixed_chi, 2 revolutions (40 decisions), the
  # ephemeris and bicircular envs by the NMPC about their baseline. Not GatewayNRHO-v1: with one
  # decision a revolution its frames join apolune states by straight lines, which draws nothing
  # of the orbit (its page keeps the picture)
  mkdir -p "$F/videos"
  for id in $(python -c "from lunar_gym.envs import ENV_IDS; print(*ENV_IDS)"); do
    c=fixed_chi revs=2
    case $id in
      */GatewayNRHO-v1) continue ;;
      */GatewayNRHO-v*|*/BicircularNRHO-v*) c=baseline ;;
    esac
    lunar-gym simulate --env "$id" --controller $c --revs $revs --seed 0 \
      --video "$F/videos/${id#*/}.mp4"
  done
fi
if want docs; then
  # the docs site with the tutorials run (LUNAR_GYM_DOCS_GALLERY=1: every example of examples/ but
  # the PPO training; all: that one too); without it the tests' build shows their code unrun
  LUNAR_GYM_DOCS_GALLERY=${LUNAR_GYM_DOCS_GALLERY:-1} \
    python -m sphinx -W --keep-going -b html docs docs/_build/html
fi
