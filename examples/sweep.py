"""The paper's horizon sweep on a small grid: |dV| and compute time per impulse over (Np, Nc).

python examples/sweep.py     # the full study: lunar-gym sweep --env ... --np 2..10 --nc 1..5
"""

import functools

from lunar_gym.cli import make_policy
from lunar_gym.experiments import sweep
from lunar_gym.plotting import plot_sweep


def factory_for(n_p, n_c):
    return functools.partial(make_policy, controller="fixed_chi", np_=n_p, nc=n_c)


rows = sweep("lunar_gym/L2Halo-v0", factory_for, nps=[4, 6, 8], ncs=[1, 2, 3], revolutions=5)
for r in rows:
    print(
        f"Np {r['np']}, Nc {r['nc']}: {r['dv_per_impulse_mps']:.4f} m/s, {r['solve_ms_mean']:.2f} ms"
    )
plot_sweep(rows, "lunar_gym/L2Halo-v0", "sweep_l2halo.png")
