"""Disturbance models acting on the truth (never on the filter's or the controller's model).

Every component draws what it needs per episode from the episode's ``numpy.random.Generator``
(:meth:`Component.start`) and then, per control interval, gives the acceleration it adds, held
constant over each RK4 substep (:meth:`Component.held`), or, for the Sun's gravity, the parameters the
RK4 kernel evaluates at every stage (:meth:`SunGravity.sun`). Accelerations are nondimensional
(LU/TU^2; one LU/TU^2 is ``CR3BPSystem.acceleration_unit_mps2`` m/s^2, 2.73e-3 m/s^2 for the paper's
Earth-Moon system).

Components
----------
* :class:`WhiteAcceleration` -- the paper's disturbance: zero-mean Gaussian acceleration with
  sigma_q = 1e-3 LU/TU^2 per axis (2.73e-6 m/s^2), drawn independently for every substep and held
  over it (so its effect per interval does not depend on the substep count's noise bookkeeping).
* :class:`BiasAcceleration` -- a constant acceleration of fixed magnitude (default 1e-3 LU/TU^2)
  with a direction drawn uniformly on the sphere per episode: the "biased" strong perturbation
  the paper describes, as a separate component.
* :class:`SolarRadiationPressure` -- a cannonball SRP acceleration along the Sun-to-spacecraft
  direction, the Sun turning in the synodic frame at w_s = n_s - 1 = -0.9252 rad/TU; area-to-mass
  ratio and reflectivity as parameters; the Sun's phase is drawn per episode.
* :class:`SunGravity` -- the Sun's third-body gravity of the bicircular model (direct minus
  barycentre term), evaluated inside the RK4 kernel at every stage.

Presets (``disturbance=`` of every entry point): ``"paper"`` (the default), ``"paper_biased"``
(plus a 1e-3 bias), ``"srp"``, ``"sun"``, ``"none"``; or a :class:`Disturbance` / a sequence of
components for anything else.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from lunar_gym.system import CR3BPSystem

__all__ = [
    "Component",
    "WhiteAcceleration",
    "BiasAcceleration",
    "SolarRadiationPressure",
    "SunGravity",
    "Disturbance",
    "PRESETS",
    "make_disturbance",
]

# Sun in Earth-Moon units (bicircular model): mass ratio to the Earth-Moon system, distance (LU)
# and the rate of its direction in the rotating frame (rad/TU), as in Boudad, Howell & Davis.
SUN_MASS = 328_900.54
SUN_DISTANCE_LU = 388.811143
SUN_RATE = -0.925195985520347
#: Solar radiation pressure at 1 AU, N/m^2.
SOLAR_PRESSURE_NPM2 = 4.56e-6


def _check_nonneg(value, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number >= 0, got {value!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


def _sun_phase(rng: np.random.Generator, shared: dict) -> float:
    """The Sun's angle from +x at t = 0, drawn once per episode and shared by the components."""
    if "sun_phase" not in shared:
        shared["sun_phase"] = rng.uniform(-math.pi, math.pi)
    return shared["sun_phase"]


class Component:
    """A disturbance component. Subclasses override :meth:`start` and :meth:`held` or :meth:`sun`."""

    #: True when the acceleration is redrawn every substep (white); False when it is constant or
    #: slowly varying over a control interval, so that it adds up coherently over the substeps.
    white = False

    #: Gaussian noise the filter should model for this component (LU/TU^2 per axis), as if it were
    #: redrawn every substep (see :meth:`Disturbance.filter_sigma` for the coherent ones).
    def filter_sigma(self, system: CR3BPSystem) -> float:
        return 0.0

    def start(self, rng: np.random.Generator, system: CR3BPSystem, shared: dict) -> dict:
        """Per-episode draws (direction, phase...); ``shared`` holds draws common to components."""
        return {}

    def held(self, episode: dict, rng: np.random.Generator, t0: float, h: float, n: int, system):
        """(n, 3) acceleration held over each of the n substeps of length h starting at t0, or None."""
        return None

    def held_into(self, episode, rng, t0, h, n, system, out: np.ndarray, first: bool) -> bool:
        """Write (``first``) or add :meth:`held` into ``out`` (n, 3); False when it gives None."""
        a = self.held(episode, rng, t0, h, n, system)
        if a is None:
            return False
        if first:
            out[...] = a
        else:
            out += a
        return True

    def sun(self, episode: dict, t0: float):
        """(4,) Sun parameters for the RK4 kernel at the interval starting at t0, or None."""
        return None


@dataclass(frozen=True)
class WhiteAcceleration(Component):
    """Zero-mean Gaussian acceleration, ``sigma`` LU/TU^2 per axis, redrawn every substep."""

    sigma: float = 1e-3
    white = True

    def __post_init__(self):
        _check_nonneg(self.sigma, "WhiteAcceleration sigma")

    def filter_sigma(self, system):
        return self.sigma

    def held(self, episode, rng, t0, h, n, system):
        return self.sigma * rng.standard_normal((n, 3))

    def held_into(self, episode, rng, t0, h, n, system, out, first):
        if not first:
            return super().held_into(episode, rng, t0, h, n, system, out, first)
        rng.standard_normal(out=out)  # the draws of held(), without a temporary
        out *= self.sigma
        return True


@dataclass(frozen=True)
class BiasAcceleration(Component):
    """Constant acceleration of ``magnitude`` LU/TU^2, direction uniform on the sphere per episode."""

    magnitude: float = 1e-3

    def __post_init__(self):
        _check_nonneg(self.magnitude, "BiasAcceleration magnitude")

    def start(self, rng, system, shared):
        d = rng.standard_normal(3)
        return {"bias": self.magnitude * d / np.linalg.norm(d)}

    def held(self, episode, rng, t0, h, n, system):
        return np.broadcast_to(episode["bias"], (n, 3))

    def filter_sigma(self, system):
        # a bias is not white noise; this keeps an EKF without bias states from over-trusting itself
        return self.magnitude / math.sqrt(3.0)


@dataclass(frozen=True)
class SolarRadiationPressure(Component):
    """Cannonball SRP: ``reflectivity`` * P_sun * ``area_to_mass_m2_per_kg`` along Sun -> spacecraft."""

    area_to_mass_m2_per_kg: float = 0.01
    reflectivity: float = 1.3

    def __post_init__(self):
        _check_nonneg(self.area_to_mass_m2_per_kg, "area_to_mass_m2_per_kg")
        _check_nonneg(self.reflectivity, "reflectivity")

    def magnitude(self, system: CR3BPSystem) -> float:
        """Acceleration magnitude, LU/TU^2."""
        mps2 = self.reflectivity * SOLAR_PRESSURE_NPM2 * self.area_to_mass_m2_per_kg
        return mps2 / system.acceleration_unit_mps2

    def start(self, rng, system, shared):
        return {"phase": _sun_phase(rng, shared)}

    def held(self, episode, rng, t0, h, n, system):
        th = episode["phase"] + SUN_RATE * (t0 + h * (np.arange(n) + 0.5))
        # away from the Sun: minus the Sun's direction
        return -self.magnitude(system) * np.stack([np.cos(th), np.sin(th), np.zeros(n)], axis=1)

    def filter_sigma(self, system):
        return self.magnitude(system) / math.sqrt(3.0)


@dataclass(frozen=True)
class SunGravity(Component):
    """The Sun's third-body gravity (bicircular model), phase drawn per episode."""

    def start(self, rng, system, shared):
        return {"phase": _sun_phase(rng, shared)}

    def sun(self, episode, t0):
        return np.array([SUN_MASS, SUN_DISTANCE_LU, SUN_RATE, episode["phase"] + SUN_RATE * t0])

    def filter_sigma(self, system):
        # the Sun's tidal acceleration near the Moon, about m_s r / a_s^3 with r ~ 1 LU
        return SUN_MASS / SUN_DISTANCE_LU**3 / math.sqrt(3.0)


@dataclass(frozen=True)
class Disturbance:
    """A composition of components; the name is for logs and summaries."""

    components: tuple = ()
    name: str = "custom"

    def __post_init__(self):
        comps = tuple(self.components)
        for c in comps:
            if not isinstance(c, Component):
                raise ValueError(f"disturbance components must be Component instances, got {c!r}")
        if sum(isinstance(c, SunGravity) for c in comps) > 1:
            raise ValueError("at most one SunGravity component")
        object.__setattr__(self, "components", comps)

    @property
    def white_sigma(self) -> float | None:
        """sigma when this is white acceleration alone, else None: an interval's draws are then
        just the (n, 3) standard normals that :meth:`interval` scales by sigma."""
        comps = self.components
        return comps[0].sigma if len(comps) == 1 and type(comps[0]) is WhiteAcceleration else None

    def filter_sigma(self, system: CR3BPSystem, substeps: int = 1) -> float:
        """White-acceleration sigma (LU/TU^2, redrawn every one of ``substeps`` substeps) a filter
        without bias states should assume for this disturbance.

        A component constant over the interval adds up coherently: its velocity error over n
        substeps of length h is a n h, where white noise of sigma gives sigma h sqrt(n). So the
        coherent components count sqrt(n) times their sigma (a filter assuming less is
        overconfident and, under ``paper_biased``, lets the estimate drift by tenths of a m/s).
        """
        n = max(int(substeps), 1)
        return math.sqrt(
            sum(c.filter_sigma(system) ** 2 * (1 if c.white else n) for c in self.components)
        )

    def start(self, rng: np.random.Generator, system: CR3BPSystem) -> list[dict]:
        """Per-episode draws of every component, in order (one Sun phase shared by all)."""
        shared: dict = {}
        return [c.start(rng, system, shared) for c in self.components]

    def interval(self, episodes, rng, t0: float, h: float, n: int, system):
        """(accel (n, 3) or None, sun (4,) or None) for the interval of n substeps from t0."""
        acc = np.empty((n, 3))
        held, sun = self.interval_into(episodes, rng, t0, h, n, system, acc)
        return (acc if held else None), sun

    def interval_into(self, episodes, rng, t0, h, n, system, acc: np.ndarray):
        """:meth:`interval` writing the acceleration into ``acc`` (n, 3), zero when none is held.

        Returns (whether any component holds an acceleration, sun (4,) or None).
        """
        held = False
        sun = None
        for c, ep in zip(self.components, episodes, strict=True):
            held = c.held_into(ep, rng, t0, h, n, system, acc, not held) or held
            s = c.sun(ep, t0)
            if s is not None:
                sun = s
        if not held:
            acc[...] = 0.0
        return held, sun


PRESETS = {
    "paper": lambda: Disturbance((WhiteAcceleration(1e-3),), "paper"),
    "paper_biased": lambda: Disturbance(
        (WhiteAcceleration(1e-3), BiasAcceleration(1e-3)), "paper_biased"
    ),
    "srp": lambda: Disturbance((SolarRadiationPressure(),), "srp"),
    "sun": lambda: Disturbance((SunGravity(),), "sun"),
    "none": lambda: Disturbance((), "none"),
}


def make_disturbance(spec="paper") -> Disturbance:
    """A :class:`Disturbance` from a preset name, a Disturbance, or a sequence of components."""
    if isinstance(spec, Disturbance):
        return spec
    if isinstance(spec, str):
        try:
            return PRESETS[spec]()
        except KeyError:
            raise ValueError(
                f"unknown disturbance preset {spec!r}; valid presets: {', '.join(PRESETS)}"
            ) from None
    if isinstance(spec, Component):
        return Disturbance((spec,))
    if isinstance(spec, Sequence):
        return Disturbance(tuple(spec))
    raise ValueError(
        f"disturbance must be a preset name ({', '.join(PRESETS)}), a Disturbance or a sequence "
        f"of components, got {spec!r}"
    )
