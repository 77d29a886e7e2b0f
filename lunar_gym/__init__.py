"""lunar_gym: station-keeping on cislunar periodic-orbit families.

The world (physics, orbit families, navigation, environments) lives here; the policies live in the
sibling package ``controllers``. See README.md for the layout.
"""

from lunar_gym.dynamics import libration_points
from lunar_gym.orbits.families import family_names as families
from lunar_gym.orbits.families import load_family
from lunar_gym.system import CR3BPSystem

__all__ = ["CR3BPSystem", "libration_points", "load_family", "families", "FamilyModel"]
__version__ = "0.1.0"


def __getattr__(name):  # FamilyModel imported lazily: it pulls in casadi and scipy.spatial
    if name == "FamilyModel":
        from lunar_gym.family_model import FamilyModel

        return FamilyModel
    raise AttributeError(f"module 'lunar_gym' has no attribute {name!r}")
