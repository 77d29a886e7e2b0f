"""
The NMPC with the EKF in the loop
=================================

The env's filter estimates the state from range and line-of-sight measurements; the NMPC plans
from the estimate, never the truth. How large are the estimation errors, and do they stay inside
the filter's own 3-sigma envelope?
"""

import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np

import lunar_gym  # noqa: F401
from controllers.specs import make_policy
from lunar_gym.rollout import rollout

env = gym.make("lunar_gym/L2Halo-v0", revolutions=10)
r = rollout(env, make_policy("fixed_chi", env), seed=0)
s = env.unwrapped.system
error = r.estimate - r.truth
inside = np.abs(error)[1:] <= 3 * r.sigma[1:]
print(f"estimation error inside 3 sigma: {100 * inside.mean():.1f}% of the components")
print(f"position error RMS {r.summary['est_position_rms_km']:.2f} km")

# %%
# The position error per axis and the filter's 3-sigma envelope (km):
fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
for i, (ax, name) in enumerate(zip(axes, "xyz", strict=True)):
    ax.plot(r.time_days, s.to_km(error[:, i]), lw=1)
    ax.fill_between(r.time_days, -3 * s.to_km(r.sigma[:, i]), 3 * s.to_km(r.sigma[:, i]), alpha=0.2)
    ax.set(ylabel=f"{name} error (km)")
axes[-1].set_xlabel("time (days)")
axes[0].set_title("estimate minus truth, and the filter's 3 sigma")
fig.tight_layout()
plt.show()
