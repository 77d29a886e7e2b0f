"""
Fly the paper's NMPC
====================

Keep a spacecraft in the L2 southern halo family with the family-tracking NMPC (``fixed_chi``),
then fly conventional tracking of the starting orbit (``reference_trajectory``) on the same seed:
the same start, noise and disturbance.
"""

import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np

import lunar_gym  # noqa: F401  (registers the envs)
from controllers.specs import make_policy
from lunar_gym.rollout import rollout

env = gym.make("lunar_gym/L2Halo-v0", revolutions=10)
runs = {}
for strategy in ("fixed_chi", "reference_trajectory"):
    policy = make_policy(strategy, env)  # FamilyNMPC: the paper's weights, the family's horizons
    runs[strategy] = rollout(env, policy, seed=0)

# %%
# What each strategy spent, how close it stayed and how long a solve took:
print(f"{'strategy':21} {'dV (m/s)':>9} {'mean km':>8} {'max km':>7} {'solve ms':>9} in the tube")
for strategy, r in runs.items():
    s = r.summary
    print(
        f"{strategy:21} {s['dv_total_mps']:9.2f} {s['distance_mean_km']:8.1f} "
        f"{s['distance_max_km']:7.1f} {s['solve_ms_median']:9.2f} {s['success']}"
    )
ratio = (
    runs["fixed_chi"].summary["dv_total_mps"] / runs["reference_trajectory"].summary["dv_total_mps"]
)
print(f"family tracking spends {ratio:.2f} of the conventional tracker's dV")

# %%
# The distance to the family and the dV spent, against time:
fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.5))
for strategy, r in runs.items():
    a.plot(r.time_days, r.distance_km, label=strategy)
    b.plot(r.time_days[:-1], np.cumsum(r.dv_mps), label=strategy)  # impulses open the steps
a.set(xlabel="time (days)", ylabel="distance to the family (km)")
b.set(xlabel="time (days)", ylabel="total dV (m/s)")
b.legend()
fig.tight_layout()
plt.show()
