"""
The Gateway scenario
====================

``GatewayNRHO-v1``: the 9:2 L2 southern NRHO corrected into DE421's ephemeris world (the Earth,
the Moon, the Sun and solar radiation pressure), flown as operations fly it: a filter over ground
tracking, one maneuver opportunity per revolution at apolune, execution errors. Two controllers,
the same seeds: x-axis-crossing control as flown (``xac``, CAPSTONE-style) and the NMPC about the
ephemeris baseline (``baseline``). A few revolutions here; the year-long campaigns are on the
docs' page "Operations at the Gateway NRHO".
"""

import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np

import lunar_gym  # noqa: F401
from controllers.specs import make_policy
from lunar_gym.rollout import rollout

env = gym.make("lunar_gym/GatewayNRHO-v1", revolutions=8)
runs = {}
for name in ("xac", "baseline"):
    runs[name] = [rollout(env, make_policy(name, env), seed=seed) for seed in (0, 1)]

print("| controller | seed | dV (m/s) | mean / max distance to the baseline (km) | in the tube |")
print("|---|---|---|---|---|")
for name, rs in runs.items():
    for seed, r in enumerate(rs):
        s = r.summary
        print(
            f"| {name} | {seed} | {s['dv_total_mps']:.3f} | {s['distance_mean_km']:.1f} / "
            f"{s['distance_max_km']:.1f} | {s['success']} |"
        )

# %%
# The distance to the baseline at each decision and the dV spent, seed 0:
fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.5))
for name, rs in runs.items():
    r = rs[0]
    a.plot(r.time_days, r.distance_km, "o-", label=name)
    b.step(r.time_days[:-1], 1000 * np.cumsum(r.dv_mps), where="post", label=name)
a.set(xlabel="time (days)", ylabel="distance to the baseline (km)")
b.set(xlabel="time (days)", ylabel="total dV (mm/s)")
b.legend()
fig.tight_layout()
plt.show()
