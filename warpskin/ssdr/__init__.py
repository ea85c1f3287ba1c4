"""Part I: smooth skinning decomposition with rigid bones (SSDR, Le & Deng 2012).

* ``solver.py`` - :class:`SSDRSolver` and :func:`decompose`, the orchestration.
* ``clustering.py`` - the initialisation: every vertex on one of B bones.
* ``steps.py`` - :class:`TransformFitter` and :class:`WeightStep`, the two steps
  of the alternation (also used by skeleton extraction and weight reduction).
* ``given.py`` - given rigs: :func:`fit_weights`, :func:`fit_transforms` (locked
  bones), :func:`fit_rig` (locked bones plus helpers).
* ``subspace.py`` - the trajectory subspace that ranks bones cheaply.
* ``memory.py`` - the memory a decomposition needs, checked up front.
* ``kernels_*.py`` - their Warp kernels: moments, transforms, weights,
  subspace, clustering.
"""

from .given import RigFit, fit_rig, fit_transforms, fit_weights
from .solver import SSDRSolver, decompose

__all__ = ["SSDRSolver", "decompose", "fit_weights", "fit_transforms", "fit_rig", "RigFit"]
