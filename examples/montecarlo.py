"""A Monte Carlo campaign of the paper's NMPC on the L2 halo family, on two local processes.

    python examples/montecarlo.py          # then: python examples/montecarlo.py again resumes

The same as ``lunar-gym montecarlo --env lunar_gym/L2Halo-v0 --runs 50 --revs 10 --workers 2
--out mc_l2halo``; pass ``scheduler="tcp://host:8786"`` to run_campaign for a Dask cluster.
"""

import functools

from lunar_gym.cli import make_policy
from lunar_gym.experiments import CampaignConfig, run_campaign

config = CampaignConfig(
    "lunar_gym/L2Halo-v0",
    functools.partial(make_policy, controller="fixed_chi"),  # built in each worker
    {"revolutions": 10},
    label="fixed_chi",
)
if __name__ == "__main__":  # the process pool spawns workers that import this file
    summary = run_campaign(config, runs=50, out="mc_l2halo", workers=2)
    print({k: summary[k] for k in ("runs", "success_rate", "dv_total_mps_median", "wall_s")})
