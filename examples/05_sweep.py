"""
A horizon sweep
===============

The paper's study of the prediction and control horizons (Np, Nc) on a small grid: dV per
impulse and solve time per impulse. The full study is ``lunar-gym sweep --env ... --np 2..10
--nc 1..5`` (``docs/figures/make.sh sweeps``; its results are on the docs' results pages).
"""

import functools

import matplotlib.pyplot as plt

from lunar_gym.cli import make_policy
from lunar_gym.experiments import sweep


def factory_for(n_p, n_c):
    return functools.partial(make_policy, controller="fixed_chi", np_=n_p, nc=n_c)


rows = sweep("lunar_gym/L2Halo-v0", factory_for, nps=[4, 8], ncs=[1, 2], revolutions=5)
print("| Np | Nc | dV per impulse (mm/s) | solve (ms) | in the tube |")
print("|---|---|---|---|---|")
for r in rows:
    print(
        f"| {r['np']} | {r['nc']} | {1000 * r['dv_per_impulse_mps']:.1f} | "
        f"{r['solve_ms_mean']:.2f} | {r['success']} |"
    )

# %%
# dV per impulse against Np, one line per Nc:
fig, ax = plt.subplots(figsize=(5, 3.5))
for nc in sorted({r["nc"] for r in rows}):
    pts = [(r["np"], 1000 * r["dv_per_impulse_mps"]) for r in rows if r["nc"] == nc]
    ax.plot(*zip(*pts, strict=True), "o-", label=f"Nc {nc}")
ax.set(xlabel="Np", ylabel="dV per impulse (mm/s)", title="L2 halo, 5 revolutions")
ax.set_xticks(sorted({r["np"] for r in rows}))
ax.legend()
fig.tight_layout()
plt.show()
