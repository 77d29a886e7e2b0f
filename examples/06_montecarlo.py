"""
A small Monte Carlo campaign
============================

The paper's Monte Carlo on the L2 halo family, small: 20 runs of 5 revolutions of the NMPC, each
with its own insertion error, noise and disturbance (seeds 0-19). The campaign writes every
finished run to ``runs.csv`` and a summary; the same as ``lunar-gym montecarlo --env
lunar_gym/L2Halo-v0 --runs 20 --revs 5 --out OUT`` (``workers=2`` runs two processes, a Dask
``scheduler`` a cluster: the same rows).
"""

import csv
import functools
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt

from lunar_gym.cli import make_policy
from lunar_gym.experiments import CampaignConfig, run_campaign

config = CampaignConfig(
    "lunar_gym/L2Halo-v0",
    functools.partial(make_policy, controller="fixed_chi"),  # built where the runs run
    {"revolutions": 5},
    label="fixed_chi",
)
out = Path(tempfile.mkdtemp()) / "mc_l2halo"
summary = run_campaign(config, runs=20, out=out, workers=1)
for k in (
    "runs",
    "success_rate",
    "dv_total_mps_median",
    "dv_total_mps_p95",
    "convergence_days_median",
):
    print(f"{k:25} {summary[k]:.3g}")

# %%
# Every run's total dV and mean distance to the family:
with (out / "runs.csv").open() as f:
    rows = list(csv.DictReader(f))
fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.2))
a.hist([float(r["dv_total_mps"]) for r in rows], bins=10)
a.set(xlabel="total dV over 5 revolutions (m/s)", ylabel="runs")
b.hist([float(r["distance_mean_km"]) for r in rows], bins=10)
b.set(xlabel="mean distance to the family (km)")
fig.tight_layout()
plt.show()
