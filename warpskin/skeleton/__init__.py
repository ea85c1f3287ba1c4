"""Part II: skeleton extraction (Le & Deng 2014): a joint hierarchy from the animation alone.

* ``solver.py`` - :class:`SkeletonSolver` and :func:`extract_skeleton`: prune,
  topology, joints, transforms with joint constraints, smooth weights.
* ``topology.py`` - joint positions, the spanning tree, bone lengths (numpy).

Built on Part I's steps (:mod:`warpskin.ssdr.steps`) and clustering.
"""

from .solver import SkeletonSolver, default_start_bones, extract_skeleton
from .topology import bone_length_change, joint_solve, spanning_tree, tree_order

__all__ = ["SkeletonSolver", "bone_length_change", "default_start_bones", "extract_skeleton", "joint_solve",
           "spanning_tree", "tree_order"]
