"""
Train PPO and compare it with the NMPC
======================================

Train a PPO agent (Stable-Baselines3, the ``rl`` extra) on ``L2Halo-v0`` for about a minute and a
half, then fly it and the NMPC on the same ten held-out seeds (training evaluates on seeds from
1,000,000), beside the policy shipped for the env (``pretrained``, trained for ten minutes). In
the run this page shows, PPO kept every held-out episode in the tube within a minute; its saving
over the NMPC's dV is mostly that of flying farther from the family (the docs' learned-comparators
page places both against the NMPC's curve of dV against distance).

The docs build runs this one only with ``LUNAR_GYM_DOCS_GALLERY=all``.
"""

import tempfile
from pathlib import Path

import gymnasium as gym
import matplotlib.pyplot as plt

import lunar_gym  # noqa: F401
from controllers.rl import train
from controllers.specs import make_policy
from lunar_gym.experiments import evaluate_policy

out = Path(tempfile.mkdtemp()) / "ppo"
train("ppo", "L2Halo-v0", out, minutes=1.5, seed=0, eval_freq=20_000)  # best.npz: the best so far

env = gym.make("lunar_gym/L2Halo-v0", revolutions=10)
seeds = range(1000, 1010)
rows = []
for label, spec in (("PPO, 1.5 min", str(out / "best.npz")), ("NMPC fixed_chi", "fixed_chi"),
                    ("shipped PPO", "pretrained")):  # fmt: skip
    row, _ = evaluate_policy(env, make_policy(spec, env), seeds, label)
    rows.append(row)

print("| policy | in the tube | dV per rev (m/s) | mean distance (km) | compute per action (ms) |")
print("|---|---|---|---|---|")
for r in rows:
    print(
        f"| {r['policy']} | {100 * r['success_rate']:.0f}% | {r['dv_per_rev_mps']:.3f} | "
        f"{r['distance_mean_km']:.1f} | {r['compute_ms_per_action']:.3f} |"
    )

# %%
# The learning curve: the held-out evaluations during training (``evaluations.csv``), with the
# NMPC's dV per revolution on the ten seeds above for reference.
import csv  # noqa: E402

with (out / "evaluations.csv").open() as f:
    ev = list(csv.DictReader(f))
steps = [int(r["steps"]) / 1000 for r in ev]
fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.5))
a.plot(steps, [100 * float(r["success_rate"]) for r in ev], "o-")
a.set(xlabel="env steps (thousands)", ylabel="held-out episodes in the tube (%)")
b.plot(steps, [float(r["dv_per_rev_mps"]) for r in ev], "o-", label="PPO")
b.axhline(rows[1]["dv_per_rev_mps"], color="grey", ls="--", label="NMPC fixed_chi")
b.set(xlabel="env steps (thousands)", ylabel="dV per revolution (m/s)")
b.legend()
fig.tight_layout()
plt.show()
