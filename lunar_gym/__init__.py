"""lunar_gym: station-keeping on cislunar periodic-orbit families.

The world (physics, orbit families, navigation, environments) lives here; the policies live in the
sibling package ``controllers``. See README.md for the layout.
"""

from lunar_gym import envs  # noqa: E402,F401  (registers the Gymnasium ids)
from lunar_gym.catalogue import load_family
from lunar_gym.dynamics import libration_points
from lunar_gym.family_model import FamilyModel
from lunar_gym.orbits.families import family_names as families
from lunar_gym.system import CR3BPSystem

__all__ = ["CR3BPSystem", "FamilyModel", "libration_points", "load_family", "families"]
__version__ = "0.3.0"
