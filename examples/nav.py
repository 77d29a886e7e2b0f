"""The NMPC with the EKF in the loop: estimation errors against their 3-sigma envelope.

python examples/nav.py       # same as: lunar-gym nav --env lunar_gym/L2Halo-v0 --revs 10 --out nav
"""

import gymnasium as gym
import numpy as np

import lunar_gym  # noqa: F401
from controllers.nmpc import FamilyNMPC
from lunar_gym.plotting import plot_navigation
from lunar_gym.rollout import rollout

env = gym.make("lunar_gym/L2Halo-v0", revolutions=10)
r = rollout(env, FamilyNMPC(env), seed=0)
s = env.unwrapped.system
inside = np.abs(r.estimate - r.truth)[1:] <= 3 * r.sigma[1:]
print(f"estimation error inside 3 sigma: {100 * inside.mean():.1f}% of the components")
print(f"position error RMS {r.summary['est_position_rms_km']:.2f} km")
plot_navigation(r, env.unwrapped.model, "nav_l2halo.png")
