"""
The family model
================

Load a shipped family model, evaluate it over (chi, nu), project a state onto it, and correct a
member afresh. chi says which orbit (here the perilune radius), nu where on it.
"""

import matplotlib.pyplot as plt
import numpy as np

import lunar_gym
from lunar_gym.catalogue import find_members

model = lunar_gym.load_family("L2_nrho_south")  # shipped, mu = 0.01215
s = model.system
lo, hi = s.to_km(np.array(model.chi_range))
print(f"{model.name}: chi is the {model.chi_definition.value}, from {lo:,.0f} to {hi:,.0f} km")

chi = np.mean(model.chi_range)
nu = np.linspace(-np.pi, np.pi, 8, endpoint=False)
states = model.evaluate(chi, nu)  # (8, 6), nondimensional
print(
    f"period of the member at chi = {s.to_km(chi):,.0f} km: {s.to_days(model.period(chi)):.2f} days"
)

# %%
# A state 20 km off the family: the nearest family point and the distance to it (the env's
# state-space distance, where a velocity error counts as the position error it makes over a
# radian of the orbit).
off = states[3] + np.array([s.from_km(20.0), 0, 0, 0, 0, 0])
p = model.project(off)
print(
    f"projected: chi = {s.to_km(p.chi):,.1f} km, nu = {p.nu:.3f} rad, distance {s.to_km(p.distance):.2f} km"
)

# %%
# The member with a given period, corrected afresh by differential correction (the 9:2 NRHO is
# near 6.56 days):
(member,) = find_members("L2_nrho_south", period=s.from_days(6.56))
print(
    f"6.56-day member: perilune {s.to_km(member['perilune']):,.0f} km, "
    f"periodicity error {member['closure']:.1e}"
)

# %%
# Members across the model's range, evaluated on a grid of nu, in the x-z and y-z planes of the
# rotating frame (km from the barycentre):
nus = np.linspace(-np.pi, np.pi, 200)
fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4.5))
for c in np.linspace(*model.chi_range, 7):
    x = s.to_km(model.evaluate(np.full_like(nus, c), nus)[:, :3])
    label = f"chi {s.to_km(c):,.0f} km"
    a.plot(x[:, 0], x[:, 2], label=label)
    b.plot(x[:, 1], x[:, 2])
a.plot(s.to_km(1 - s.mu), 0, "o", color="grey")
b.plot(0, 0, "o", color="grey")
a.set(xlabel="x (km)", ylabel="z (km)", aspect="equal", title="x-z")
b.set(xlabel="y (km)", ylabel="z (km)", aspect="equal", title="y-z")
a.legend(fontsize=7)
fig.tight_layout()
plt.show()
