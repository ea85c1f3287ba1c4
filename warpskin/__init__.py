"""warpskin: animated meshes to UsdSkel rigs, on NVIDIA Warp.

Public API (imported lazily so that ``import warpskin`` stays light):

* :func:`load_animation` - a USD stage or an OBJ/PLY/OFF sequence to a :class:`MeshAnimation`.
* :func:`decompose` - SSDR: bones, transforms and K-sparse weights.
* :func:`extract_skeleton` - a joint hierarchy with smooth weights (Le & Deng 2014).
* :func:`write_usd` - a :class:`Decomposition` to a UsdSkel stage.
* :func:`fit_weights`, :func:`fit_transforms`, :func:`fit_rig` - given rigs: weights for
  given transforms, transforms for given weights (locked bones), locked bones plus helpers.
"""

from __future__ import annotations

from .lazy import lazy_attributes

from .errors import InputError, OutputError, SolveError, WarpskinError

__version__ = "0.1.0"

_LAZY = {
    "MeshAnimation": "warpskin.animation",
    "Skinning": "warpskin.model",
    "Skeleton": "warpskin.model",
    "Decomposition": "warpskin.model",
    "ErrorStats": "warpskin.metrics",
    "load_animation": "warpskin.io",
    "write_usd": "warpskin.io",
    "decompose": "warpskin.ssdr",
    "Report": "warpskin.report",
    "extract_skeleton": "warpskin.skeleton",
    "TwoLayer": "warpskin.model",
    "reduce_weights": "warpskin.compression",
    "compress": "warpskin.compression",
    "load_two_layer": "warpskin.io.twolayer",
    "write_two_layer": "warpskin.io.twolayer",
    "batch": "warpskin.batching",
    "fit_weights": "warpskin.ssdr.given",
    "fit_transforms": "warpskin.ssdr.given",
    "fit_rig": "warpskin.ssdr.given",
}

__all__ = ["InputError", "OutputError", "SolveError", "WarpskinError", *_LAZY]


__getattr__ = lazy_attributes(__name__, _LAZY, globals())
