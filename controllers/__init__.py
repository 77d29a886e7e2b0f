"""Policies: observation in, impulse out. They see the world only through observations and the public
models (``FamilyModel``, ``CR3BPSystem``, ``dynamics``); ``lunar_gym`` never imports this package
except in its command line."""

from controllers.base import Policy, ZeroPolicy

__all__ = ["Policy", "ZeroPolicy"]
