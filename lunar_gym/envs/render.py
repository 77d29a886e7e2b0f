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
        self._axes: list = []
        self._title = None

    def start(self, truth, est):
        self.truth = [self.model.system.to_km(truth[:3])]
        self.est = [self.model.system.to_km(est[:3])]

    def add(self, truth, est):
        self.truth.append(self.model.system.to_km(truth[:3]))
        self.est.append(self.model.system.to_km(est[:3]))

    def _figure(self):
        """The figure, made on first use with its static parts (the family, labels, legend, layout)
        and the artists each frame updates: laying a figure out costs more than drawing it, so a
        video's frames reuse one (about 5 times faster than a new figure a frame)."""
        if self._fig is not None:
            return self._fig
        if self.mode == "rgb_array":
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            fig = Figure(figsize=(9, 3.2), dpi=80)
            FigureCanvasAgg(fig)
        else:
            import matplotlib.pyplot as plt

            plt.ion()
            fig = plt.figure(figsize=(9, 3.2), dpi=80)
        names = "xyz"
        self._axes = []
        for k, (a, b) in enumerate(((0, 1), (0, 2), (1, 2))):
            ax = fig.add_subplot(1, 3, k + 1)
            for orbit in self.family:
                ax.plot(orbit[:, a], orbit[:, b], color="0.75", lw=0.7)
            truth = ax.plot([], [], color="C0", lw=1.2, label="truth")[0]
            est = ax.plot([], [], color="C1", lw=0.8, ls="--", label="estimate")[0]
            now = ax.plot([], [], "o", color="C3", ms=4)[0]
            ax.set_xlabel(f"{names[a]} (km)")
            ax.set_ylabel(f"{names[b]} (km)")
            ax.ticklabel_format(style="sci", scilimits=(-3, 4))
            if k == 0:
                ax.legend(fontsize=7, loc="upper right")
            self._axes.append((ax, (a, b), truth, est, now))
        self._title = fig.suptitle(f"{self.model.name}", fontsize=9)
        fig.tight_layout()
        self._fig = fig
        return fig

    def _draw(self):
        fig = self._figure()
        truth = np.array(self.truth)
        est = np.array(self.est)
        for ax, (a, b), line, dashed, now in self._axes:
            line.set_data(truth[:, a], truth[:, b])
            dashed.set_data(est[:, a], est[:, b])
            now.set_data(truth[-1:, a], truth[-1:, b])
            ax.relim()
            ax.autoscale_view()
        self._title.set_text(f"{self.model.name}: step {len(truth) - 1}")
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
        if self._fig is not None and self.mode == "human":
            import matplotlib.pyplot as plt

            plt.close(self._fig)
        self._fig = None
