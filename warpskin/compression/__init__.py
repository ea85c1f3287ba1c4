"""Part III: weight reduction and two-layer compression (Le & Deng 2013).

* ``reduce.py`` - :func:`reduce_weights`: the same rig with at most K
  influences per vertex (Part I's weight step on the rig's own deformation).
* ``twolayer.py`` - :func:`compress`: the two-layer model ``W ≈ D A``
  (virtual bones, two per vertex), block coordinate descent.
* ``kernels_reduce.py``, ``kernels_twolayer.py`` - their Warp kernels.

Both take a rig's :class:`~warpskin.model.Skinning` (numpy) and give numpy back.
"""

from .reduce import WeightReduction, reduce_weights, truncate
from .twolayer import TwoLayerSolver, check_compress, compress

__all__ = ["TwoLayerSolver", "WeightReduction", "check_compress", "compress", "reduce_weights", "truncate"]
