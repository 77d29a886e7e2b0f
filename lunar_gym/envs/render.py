"""Frames of a family-keeping episode: the trajectory against the family, three projections (km)."""

from __future__ import annotations

import numpy as np

from lunar_gym.plotting import family_orbits_km

__all__ = ["Renderer"]


class Renderer:
    """Draws the true and estimated trajectory over a few family members (matplotlib, Agg)."""

    def __init__(self, model, mode: str, n_members: int = 7):
        self.model = model
        self.mode = mode
        self.family = family_orbits_km(model, n_members)
        self.truth: list[np.ndarray] = []
        self.est: list[np.ndarray] = []
        self._fig = None

    def start(self, truth, est):
        self.truth = [self.model.system.to_km(truth[:3])]
        self.est = [self.model.system.to_km(est[:3])]

    def add(self, truth, est):
        self.truth.append(self.model.system.to_km(truth[:3]))
        self.est.append(self.model.system.to_km(est[:3]))

    def _draw(self):
        import matplotlib

        if self.mode == "rgb_array":
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            fig = Figure(figsize=(9, 3.2), dpi=80)
            FigureCanvasAgg(fig)
        else:
            import matplotlib.pyplot as plt

            if self._fig is None:
                plt.ion()
                self._fig = plt.figure(figsize=(9, 3.2), dpi=80)
            fig = self._fig
            fig.clf()
        del matplotlib
        truth = np.array(self.truth)
        est = np.array(self.est)
        for k, (a, b) in enumerate(((0, 1), (0, 2), (1, 2))):
            ax = fig.add_subplot(1, 3, k + 1)
            for orbit in self.family:
                ax.plot(orbit[:, a], orbit[:, b], color="0.75", lw=0.7)
            ax.plot(truth[:, a], truth[:, b], color="C0", lw=1.2, label="truth")
            ax.plot(est[:, a], est[:, b], color="C1", lw=0.8, ls="--", label="estimate")
            ax.plot(truth[-1, a], truth[-1, b], "o", color="C3", ms=4)
            names = "xyz"
            ax.set_xlabel(f"{names[a]} (km)")
            ax.set_ylabel(f"{names[b]} (km)")
            ax.ticklabel_format(style="sci", scilimits=(-3, 4))
            if k == 0:
                ax.legend(fontsize=7, loc="best")
        fig.suptitle(f"{self.model.name}: step {len(truth) - 1}", fontsize=9)
        fig.tight_layout()
        return fig

    def frame(self) -> np.ndarray:
        fig = self._draw()
        fig.canvas.draw()
        return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()

    def show(self):
        import matplotlib.pyplot as plt

        self._draw()
        plt.pause(0.001)

    def close(self):
        if self._fig is not None:
            import matplotlib.pyplot as plt

            plt.close(self._fig)
            self._fig = None
