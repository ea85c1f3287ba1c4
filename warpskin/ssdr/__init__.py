"""Part I: smooth skinning decomposition with rigid bones (SSDR, Le & Deng 2012).

* ``solver.py`` - :class:`SSDRSolver` and :func:`decompose`, the orchestration.
* ``clustering.py`` - the initialisation: every vertex on one of B bones.
* ``steps.py`` - :class:`TransformFitter` and :class:`WeightStep`, the two steps
  of the alternation (also used by skeleton extraction and weight reduction).
* ``given.py`` - given rigs: :func:`fit_weights`, :func:`fit_transforms` (locked
  bones), :func:`fit_rig` (locked bones plus helpers).
* ``subspace.py`` - the trajectory subspace that ranks bones cheaply.
* ``memory.py`` - the memory a decomposition needs, checked up front.
* ``stopping.py`` - the solve's default stop (read by the jobs without importing Warp).
* ``kernels_*.py`` - their Warp kernels: moments, transforms, weights,
  subspace, clustering.
"""

from ..lazy import lazy_attributes

# Imported at first use, as the top-level package does: ``warpskin.ssdr.stopping`` is read
# before Warp may be imported (see there).
_LAZY = {
    "SSDRSolver": "warpskin.ssdr.solver",
    "decompose": "warpskin.ssdr.solver",
    "fit_weights": "warpskin.ssdr.given",
    "fit_transforms": "warpskin.ssdr.given",
    "fit_rig": "warpskin.ssdr.given",
    "RigFit": "warpskin.ssdr.given",
}

__all__ = list(_LAZY)


__getattr__ = lazy_attributes(__name__, _LAZY, globals())
