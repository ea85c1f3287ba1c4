"""Procedural animated meshes made from a known linear blend skinning rig.

:func:`tube`, :func:`creature` and :func:`articulated` return ``(animation,
skinning, skeleton)``: the animation to decompose and the ground-truth rig
that produced it (contract in ``generators.py``). Numpy only (no Warp).
"""

from .generators import articulated, creature, tube

__all__ = ["tube", "creature", "articulated"]
