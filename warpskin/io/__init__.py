"""Reading and writing warpskin's data: USD (pxr) and mesh sequences (trimesh).

Nothing here knows about Warp. pxr and trimesh are imported on first use, so
``import warpskin.io`` stays light.

The public face:

* :func:`load_animation` - a USD stage or an OBJ/PLY/OFF sequence to a MeshAnimation.
* :func:`write_usd` - a Decomposition to a UsdSkel stage.
* :func:`write_animation` - a MeshAnimation to a plain animated UsdGeom stage.
* :func:`write_two_layer` / :func:`load_two_layer` - a compressed rig: UsdSkel plus its two-layer factors.
* :func:`bake_points` - a UsdSkel asset's skinned points, by UsdSkel's own skinning.
* :func:`load_skinned` - any UsdSkel-skinned asset as a Decomposition (weights, transforms, joints).
* :func:`load_rig` / :func:`write_rig` - a given RIG read for an animation, and a result written on its joints.
* :func:`has_animated_mesh` - whether a stage holds a mesh :func:`load_animation` can read.
* :func:`validation_errors` - OpenUSD's own validators, run on a stage.
* :func:`atomic_output` / :func:`check_output_path` - safe output files.

What lives where:

* ``load.py`` - :func:`load_animation`: which reader a path goes to.
* ``usd_read.py`` - :func:`load_usd`, :func:`has_animated_mesh`,
  ``animated_meshes``, ``open_stage`` (every reader opens stages through it).
* ``usd_result.py`` - :func:`write_usd` and ``author_skinned_stage``: the whole
  result (one rig, takes as a ``clip`` variant set, corrective shapes).
* ``usd_write.py`` - :func:`write_animation`, :func:`validation_errors`;
  ``author_rig`` / ``author_animation_stage``
  (the stage in memory), ``export_stage`` (one atomic export), ``report_figures``.
* ``usd_common.py`` - Gf/numpy matrix conversion, Vt array builders, ``tf_message``.
* ``usd_info.py`` - ``usd_stage_info``: a stage's figures for :mod:`warpskin.info`.
* ``skinned.py`` - :func:`bake_points`, :func:`load_skinned`.
* ``rigs.py`` - :func:`load_rig`, :func:`write_rig` (``decompose --skeleton-from`` / ``--weights-from``).
* ``twolayer.py`` - :func:`write_two_layer`, :func:`load_two_layer`.
* ``meshseq.py`` - :func:`load_mesh_sequence` (trimesh).
* ``atomic.py`` - :func:`atomic_output`, :func:`check_output_path`.
"""

from __future__ import annotations

from ..lazy import lazy_attributes

from .atomic import atomic_output, check_output_path
from .load import load_animation

_LAZY = {
    "write_usd": "warpskin.io.usd_result",
    "write_animation": "warpskin.io.usd_write",
    "validation_errors": "warpskin.io.usd_write",
    "load_usd": "warpskin.io.usd_read",
    "has_animated_mesh": "warpskin.io.usd_read",
    "load_mesh_sequence": "warpskin.io.meshseq",
    "bake_points": "warpskin.io.skinned",
    "load_skinned": "warpskin.io.skinned",
    "write_two_layer": "warpskin.io.twolayer",
    "load_two_layer": "warpskin.io.twolayer",
    "load_rig": "warpskin.io.rigs",
    "write_rig": "warpskin.io.rigs",
}

__all__ = ["load_animation", "atomic_output", "check_output_path", *_LAZY]


__getattr__ = lazy_attributes(__name__, _LAZY, globals())


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
