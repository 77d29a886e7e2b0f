"""Run the family-keeping environment with a policy and save a frame of the trajectory.

python examples/run_env.py [out.png]
"""

import sys

import gymnasium as gym
import numpy as np

import lunar_gym  # noqa: F401  (registers the ids)
from controllers import ZeroPolicy

env = gym.make("lunar_gym/L2Halo-v0", revolutions=3, render_mode="rgb_array")
policy = ZeroPolicy()  # the uncontrolled baseline: watch it leave the family
obs, info = env.reset(seed=0)
total = 0.0
while True:
    action, _ = policy.predict(obs)
    obs, reward, terminated, truncated, info = env.step(action)
    total += reward
    if terminated or truncated:
        break
print(
    f"after {info['time_days']:.1f} days: {info['termination'] or 'truncated'}, "
    f"distance {info['distance_km']:.1f} km, dV {info['dv_total_mps']:.3f} m/s, return {total:.1f}"
)
frame = env.render()
out = sys.argv[1] if len(sys.argv) > 1 else "trajectory.png"
import matplotlib.pyplot as plt  # noqa: E402

plt.imsave(out, frame)
print("frame written to", out, np.asarray(frame).shape)
