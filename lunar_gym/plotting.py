"""Figures (matplotlib, Agg): the trajectory against the family, impulses and distance over time.

Everything drawn is in km, m/s and days, with the unit on the axis.
"""

from __future__ import annotations

import numpy as np

from lunar_gym import dynamics

__all__ = ["family_orbits_km", "plot_episode", "trajectory_km"]


def family_orbits_km(model, n_members: int = 7, points: int = 300) -> list[np.ndarray]:
    """Positions (km, rotating frame) of ``n_members`` members spread over the family, one
    revolution each (Taylor flow of the stored members)."""
    s = model.system
    m = model.members
    idx = np.linspace(0, len(m["period"]) - 1, n_members).round().astype(int)
    return [
        s.to_km(dynamics.propagate(m["state"][i], m["period"][i], s.mu,
                                   t_eval=np.linspace(0, m["period"][i], points))[:, :3])
        for i in idx
    ]  # fmt: skip


def trajectory_km(r, model, points_per_step: int = 12) -> np.ndarray:
    """The true trajectory of a rollout between its samples (km): each interval re-flown from its
    sampled state and impulse in the CR3BP (Taylor flow; the disturbance is not replayed, so the
    arcs show the shape, the samples are exact)."""
    s = model.system
    t = np.linspace(0.0, r.control_interval, points_per_step + 1)[1:]
    out = [r.truth[:1, :3]]
    for k in range(r.dv_mps.size):
        x = r.truth[k].copy()
        x[3:] += s.from_mps(r.impulses_mps[k])
        arc = dynamics.propagate(x, r.control_interval, s.mu, t_eval=t)[:, :3]
        arc[-1] = r.truth[k + 1, :3]
        out.append(arc)
    return s.to_km(np.concatenate(out))


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def plot_episode(runs: dict, model, path, title: str = "") -> None:
    """One figure: the true trajectories against the family (xy, xz, yz and 3D), cumulative dV and
    the distance to the family over time.

    ``runs`` maps a label (e.g. a strategy) to a :class:`lunar_gym.rollout.Rollout`.
    """
    family = family_orbits_km(model)
    paths = [trajectory_km(r, model) for r in runs.values()]
    fig = _figure(13, 7.5)
    names = "xyz"
    moon = model.system.to_km(np.array([1.0 - model.system.mu, 0.0, 0.0]))
    for k, (a, b) in enumerate(((0, 1), (0, 2), (1, 2))):
        ax = fig.add_subplot(2, 4, k + 1)
        ax.plot(moon[a], moon[b], "o", color="0.45", ms=4)
        for orbit in family:
            ax.plot(orbit[:, a], orbit[:, b], color="0.8", lw=0.6)
        for j, km in enumerate(paths):
            ax.plot(km[:, a], km[:, b], color=f"C{j}", lw=0.8)
        ax.set_xlabel(f"{names[a]} (km)")
        ax.set_ylabel(f"{names[b]} (km)")
        ax.ticklabel_format(style="sci", scilimits=(-3, 4))
        ax.set_aspect("equal", adjustable="datalim")
    ax3 = fig.add_subplot(2, 4, 4, projection="3d")
    for orbit in family:
        ax3.plot(orbit[:, 0], orbit[:, 1], orbit[:, 2], color="0.8", lw=0.5)
    for j, km in enumerate(paths):
        ax3.plot(km[:, 0], km[:, 1], km[:, 2], color=f"C{j}", lw=0.8)
    ax3.set_xlabel("x (km)", fontsize=7)
    ax3.set_ylabel("y (km)", fontsize=7)
    ax3.set_zlabel("z (km)", fontsize=7)
    ax3.tick_params(labelsize=6)
    ax_dv = fig.add_subplot(2, 2, 3)
    ax_d = fig.add_subplot(2, 2, 4)
    for j, (label, r) in enumerate(runs.items()):
        t = r.time_days
        ax_dv.plot(t, np.concatenate([[0.0], np.cumsum(r.dv_mps)]), color=f"C{j}", label=label)
        ax_d.plot(t, r.distance_km, color=f"C{j}", lw=0.8, label=label)
    ax_dv.set_xlabel("time (days)")
    ax_dv.set_ylabel("cumulative dV (m/s)")
    ax_d.set_xlabel("time (days)")
    ax_d.set_ylabel("distance to the family (km)")
    ax_dv.plot([], [], color="0.8", label="family members")
    ax_dv.plot([], [], "o", color="0.45", ms=4, label="Moon")
    ax_dv.legend(fontsize=8, loc="upper left")
    for ax in (ax_dv, ax_d):
        ax.grid(alpha=0.3)
    fig.suptitle(title or model.name, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
