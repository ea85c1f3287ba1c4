"""Reading and writing warpskin's data: USD (pxr) and mesh sequences (trimesh).

Nothing here knows about Warp. pxr and trimesh are imported on first use, so
``import warpskin.io`` stays light.

* :func:`load_animation` - a USD stage or an OBJ/PLY/OFF sequence to a MeshAnimation.
* :func:`write_usd` - a Decomposition to a UsdSkel stage.
* :func:`write_animation` - a MeshAnimation to a plain animated UsdGeom stage.
* :func:`bake_points` - a UsdSkel asset's skinned points, by UsdSkel's own skinning.
* :func:`load_skinned` - any UsdSkel-skinned asset as a Decomposition (weights, transforms, joints).
* :func:`atomic_output` / :func:`check_output_path` - safe output files.
"""

from __future__ import annotations

from importlib import import_module

from .atomic import atomic_output, check_output_path
from .load import load_animation

_LAZY = {
    "write_usd": "warpskin.io.usd",
    "write_animation": "warpskin.io.usd",
    "load_usd": "warpskin.io.usd",
    "load_mesh_sequence": "warpskin.io.meshseq",
    "bake_points": "warpskin.io.skinned",
    "load_skinned": "warpskin.io.skinned",
}

__all__ = ["load_animation", "write_usd", "write_animation", "atomic_output", "check_output_path", *_LAZY]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'warpskin.io' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value
