"""Two-layer skinning in USD: standard UsdSkel weights plus the factors D and A.

:func:`write_two_layer` writes the compressed rig as an ordinary UsdSkel
asset (authored in memory as :func:`warpskin.io.write_usd` does, then
exported once) whose ``primvars:skel:jointWeights`` are the product D·A -
exactly the two-layer model under linear blend skinning, so any UsdSkel
consumer plays it as warpskin computed it - and adds the factors, for
engines that can use them, on the skinned mesh:

``primvars:warpskin:twoLayer:virtualBoneIndices`` (int[], vertex, elementSize 2)
    the two virtual bones of each vertex (A's nonzero columns).
``primvars:warpskin:twoLayer:virtualBoneWeights`` (float[], vertex, elementSize 2)
    their coefficients (each pair sums to 1).
``warpskin:twoLayer:virtualBoneCount`` (int)
    V, the number of virtual bones.
``warpskin:twoLayer:dictionaryElementSize`` (int)
    c, the slots per virtual bone in the two arrays below.
``warpskin:twoLayer:dictionaryJointIndices`` (int[], V * c)
    master joints of each virtual bone, indices into the bound Skeleton's
    ``joints`` (skeleton order).
``warpskin:twoLayer:dictionaryJointWeights`` (float[], V * c)
    their weights: D's columns, non-negative, each summing to 1; unused
    slots have weight 0.

Virtual bone v moves with ``N_v = sum_s w_vs * S_joint(v, s)`` (S: UsdSkel's
skinning transforms), and vertex i is ``sum_s a_is N_{u_is} p_i``.
:func:`load_two_layer` reads it all back. Nothing here knows about Warp.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from pxr import Sdf, UsdGeom

from ..errors import InputError
from ..model import Decomposition, TwoLayer
from .atomic import check_output_path
from .skinned import load_skinned
from .usd_common import float_array, int_array
from .usd_read import open_stage
from .usd_result import author_skinned_stage
from .usd_write import author_report, export_stage, report_figures

#: Names of the two-layer attributes on the skinned mesh.
PREFIX = "warpskin:twoLayer:"
VERTEX_INDICES = f"primvars:{PREFIX}virtualBoneIndices"
VERTEX_WEIGHTS = f"primvars:{PREFIX}virtualBoneWeights"
VIRTUAL_COUNT = f"{PREFIX}virtualBoneCount"
DICT_ELEMENT_SIZE = f"{PREFIX}dictionaryElementSize"
DICT_JOINTS = f"{PREFIX}dictionaryJointIndices"
DICT_WEIGHTS = f"{PREFIX}dictionaryJointWeights"

#: Integer report figures of a two-layer fit copied onto the SkelRoot as ``warpskin:<key>``
#: (besides :data:`warpskin.io.usd_write.REPORT_ATTRIBUTES`).
TWO_LAYER_REPORT_ATTRIBUTES: tuple[str, ...] = ("virtual_bones", "card_two_layer", "card_weights")


def write_two_layer(result: Decomposition, path: str | os.PathLike) -> Path:
    """Write a compressed rig (from :func:`warpskin.compress`) as UsdSkel + two-layer factors, atomically.

    The rig is authored in memory (:func:`~warpskin.io.usd_result.author_skinned_stage`),
    the factors are added to its skinned mesh, and the stage is exported once.

    Args:
        result: a decomposition with ``two_layer`` set; its ``skinning`` must
            be the factors' product (as :func:`warpskin.compress` returns it).
        path: a ``.usd``, ``.usda`` or ``.usdc`` file; not the input file.

    Returns:
        The path written.

    Raises:
        OutputError: bad output path (checked first) or the write failed.
        ValueError: ``result.two_layer`` missing or not matching the mesh.
    """
    out = check_output_path(path, inputs=(result.animation.source,))
    factors = result.two_layer
    if factors is None:
        raise ValueError("the decomposition has no two-layer factors (use warpskin.compress)")
    n = result.skinning.vertex_count
    if factors.indices.shape != (n, 2) or factors.coefficients.shape != (n, 2):
        raise ValueError(f"two-layer coefficients {factors.indices.shape} do not match {n} vertices")
    if factors.bone_count != result.skinning.bone_count:
        raise ValueError(f"the dictionary has {factors.bone_count} rows for {result.skinning.bone_count} bones")
    joints, weights = factors.dictionary_slots()
    stage, prim = author_skinned_stage(result)
    api = UsdGeom.PrimvarsAPI(prim)
    api.CreatePrimvar(VERTEX_INDICES, Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.vertex, 2).Set(
        int_array(factors.indices)
    )
    api.CreatePrimvar(VERTEX_WEIGHTS, Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex, 2).Set(
        float_array(factors.coefficients)
    )
    prim.CreateAttribute(VIRTUAL_COUNT, Sdf.ValueTypeNames.Int, custom=True).Set(int(factors.virtual_bone_count))
    prim.CreateAttribute(DICT_ELEMENT_SIZE, Sdf.ValueTypeNames.Int, custom=True).Set(int(joints.shape[1]))
    prim.CreateAttribute(DICT_JOINTS, Sdf.ValueTypeNames.IntArray, custom=True).Set(int_array(joints))
    prim.CreateAttribute(DICT_WEIGHTS, Sdf.ValueTypeNames.FloatArray, custom=True).Set(float_array(weights))
    author_report(stage.GetDefaultPrim(), report_figures(result.report), TWO_LAYER_REPORT_ATTRIBUTES)
    export_stage(stage, out)
    return out


def load_two_layer(path: str | os.PathLike, mesh: str | None = None) -> TwoLayer:
    """Read the two-layer factors of a stage written by :func:`write_two_layer`.

    Args:
        path: the stage.
        mesh: prim path of the skinned mesh; default: the only skinned mesh.

    Returns:
        A :class:`~warpskin.model.TwoLayer` whose ``rest`` and ``transforms``
        are those of :func:`warpskin.io.load_skinned` (world space, at the
        animation's time codes), so ``TwoLayer.skin()`` gives the points any
        UsdSkel consumer shows.

    Raises:
        InputError: not a skinned asset, or no (or inconsistent) two-layer factors.
    """
    rig = load_skinned(path, mesh=mesh)
    where = f"{path}:{rig.animation.mesh_path}"
    stage = open_stage(path)
    prim = stage.GetPrimAtPath(rig.animation.mesh_path)
    api = UsdGeom.PrimvarsAPI(prim)
    values = {}
    for name in (VERTEX_INDICES, VERTEX_WEIGHTS):
        primvar = api.GetPrimvar(name)
        if not primvar or not primvar.HasAuthoredValue():
            raise InputError(f"no two-layer factors ({name} missing)", where)
        values[name] = np.asarray(primvar.Get(), dtype=np.float64)
    for name in (VIRTUAL_COUNT, DICT_ELEMENT_SIZE, DICT_JOINTS, DICT_WEIGHTS):
        attr = prim.GetAttribute(name)
        if not attr or not attr.HasAuthoredValue():
            raise InputError(f"no two-layer factors ({name} missing)", where)
        values[name] = attr.Get()
    n = rig.skinning.vertex_count
    b = rig.skinning.bone_count
    v = int(values[VIRTUAL_COUNT])
    c = int(values[DICT_ELEMENT_SIZE])
    indices = values[VERTEX_INDICES].astype(np.int32)
    coefficients = values[VERTEX_WEIGHTS]
    joints = np.asarray(values[DICT_JOINTS], dtype=np.int64)
    weights = np.asarray(values[DICT_WEIGHTS], dtype=np.float64)
    if indices.size != 2 * n or coefficients.size != 2 * n:
        raise InputError(f"two-layer coefficients for {indices.size // 2} vertices, the mesh has {n}", where)
    if v < 1 or c < 1 or joints.size != v * c or weights.size != v * c:
        raise InputError(f"dictionary arrays of {joints.size} entries for {v} virtual bones x {c} slots", where)
    indices = indices.reshape(n, 2)
    if (indices < 0).any() or (indices >= v).any():
        raise InputError(f"a virtual bone index is outside [0, {v})", where)
    if ((joints < 0) | (joints >= b))[weights != 0].any():
        raise InputError(f"a dictionary joint index is outside [0, {b})", where)
    dictionary = np.zeros((b, v))
    columns = np.repeat(np.arange(v), c)
    np.add.at(dictionary, (np.clip(joints, 0, b - 1), columns), weights)
    return TwoLayer(
        rest=rig.skinning.rest,
        dictionary=dictionary,
        indices=indices,
        coefficients=coefficients.reshape(n, 2),
        transforms=rig.skinning.transforms,
    )
