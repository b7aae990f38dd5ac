"""Blender loads the extension from here; everything lives in ``deform_addon``."""

from .deform_addon import register, unregister

__all__ = ["register", "unregister"]
