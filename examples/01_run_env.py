"""
A first episode
===============

Make an env with ``gym.make``, fly an episode with no impulse (the uncontrolled baseline: watch it
leave the family) and draw what the env renders.
"""

import gymnasium as gym
import matplotlib.pyplot as plt

import lunar_gym  # noqa: F401  (registers the ids)
from controllers import ZeroPolicy

env = gym.make("lunar_gym/L2Halo-v0", revolutions=3, render_mode="rgb_array")
policy = ZeroPolicy()
obs, info = env.reset(seed=0)
total, distance, days = 0.0, [info["distance_km"]], [info["time_days"]]
while True:
    action, _ = policy.predict(obs)
    obs, reward, terminated, truncated, info = env.step(action)
    total += reward
    distance.append(info["distance_km"])
    days.append(info["time_days"])
    if terminated or truncated:
        break
print(
    f"after {info['time_days']:.1f} days: {info['termination'] or 'truncated'}, "
    f"distance {info['distance_km']:.1f} km, dV {info['dv_total_mps']:.3f} m/s, return {total:.1f}"
)

# %%
# The env's own picture of the episode (``render_mode="rgb_array"``): the trajectory against the
# family in three projections.
frame = env.render()
fig, ax = plt.subplots(figsize=(9, 3.3))
ax.imshow(frame)
ax.set_axis_off()

# %%
# The distance to the family at every decision: without control it grows until the episode ends
# at the tube's edge.
fig, ax = plt.subplots(figsize=(6, 3))
ax.plot(days, distance)
ax.set(xlabel="time (days)", ylabel="distance to the family (km)", title="no control")
fig.tight_layout()
plt.show()
