"""Given rigs in USD: reading a RIG for an animation ANIM, writing the result beside it.

* :func:`load_rig` - RIG's Skeleton (joint paths, hierarchy, bind and rest
  transforms exactly as authored), its SkelAnimation's values and skinning
  transforms at ANIM's time codes, the Skeleton's place in ANIM's world
  (SkelRoot/Skeleton transforms, metersPerUnit and upAxis reconciled) and,
  when asked, its skinned mesh's weights.
* :func:`write_rig` - a solved result as UsdSkel with RIG's joints: joint
  tokens, bind and rest transforms copied; the joints' animation copied
  where it was kept and written from the solved motion elsewhere; helper
  joints appended; the mesh's weights copied when they were kept.

Spaces (column vectors): RIG's skeleton space maps to ANIM's world by
``to_world[t]`` (the Skeleton prim's local-to-world times the unit and axis
change); ``transforms[t, j] = to_world[t] @ skinning[t, j]`` takes a point
in skeleton space to ANIM's world. The output's Skeleton prim carries
``to_world`` as its transform, so joint values stay RIG's own.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Gf, Tf, Usd, UsdGeom, UsdSkel, Vt

from ..errors import InputError
from ..model import Decomposition, Skeleton
from .skinned import mesh_influences, skinned_mesh
from .atomic import check_output_path
from .usd_common import extent, vec3f
from .usd_result import author_skinned_stage
from .usd_write import export_stage


@dataclass
class RigMesh:
    """RIG's skinned mesh (for ``weights_from``): what the solve needs and the raw values copied.

    Attributes:
        rest: rest points in skeleton space (points @ geomBindTransform), [N, 3] float64.
        indices, weights: influences in the Skeleton's joint order, [N, K] (rows sum to one).
        face_counts, face_indices: its faces.
        raw: attribute name -> (value, metadata) copied verbatim onto the output mesh.
        raws: for several meshes read by prim path (``load_rig(mesh_paths=...)``), each
            one's ``raw`` by its path; the arrays above are theirs concatenated in that order.
    """

    rest: np.ndarray
    indices: np.ndarray
    weights: np.ndarray
    face_counts: np.ndarray
    face_indices: np.ndarray
    raw: dict = field(default_factory=dict)
    raws: dict = field(default_factory=dict)


@dataclass
class GivenRig:
    """A RIG read for an ANIM (see :func:`load_rig`).

    Attributes:
        path: the RIG file.
        skeleton: joint names (valid identifiers), parents, bind transforms in skeleton space.
        joint_tokens: the Skeleton's joint paths exactly as authored.
        bind_raw, rest_raw: its bindTransforms and restTransforms as authored (rest: None if not).
        to_world: [T, 4, 4] skeleton space to ANIM's world at ANIM's time codes.
        transforms: [T, B, 4, 4] ``to_world @ skinning``: skeleton space to ANIM's world
            (None when the motion was not asked for).
        animation_joints: the SkelAnimation's joint tokens (empty without motion).
        translations, rotations, scales: its values at ANIM's time codes, [T, J, 3]
            float32, [T, J, 4] float32 (imaginary xyz, real w), [T, J, 3] float16.
        mesh: the skinned mesh, when asked for.
    """

    path: str
    skeleton: Skeleton
    joint_tokens: list
    bind_raw: object
    rest_raw: object
    to_world: np.ndarray
    transforms: np.ndarray | None = None
    animation_joints: list = field(default_factory=list)
    translations: np.ndarray | None = None
    rotations: np.ndarray | None = None
    scales: np.ndarray | None = None
    mesh: RigMesh | None = None

    def joint_paths(self) -> list[str]:
        return [str(t) for t in self.joint_tokens]


#: Mesh attributes a kept-weights output copies from RIG's mesh.
MESH_COPY = ("points", "primvars:skel:jointIndices", "primvars:skel:jointWeights", "primvars:skel:geomBindTransform",
             "skel:joints")  # fmt: skip


def load_rig(
    path: str | os.PathLike,
    time_codes: np.ndarray,
    *,
    parameter: str = "skeleton_from",
    motion: bool = True,
    mesh: bool = False,
    up_axis: str = "Y",
    meters_per_unit: float = 0.01,
    mesh_paths: list[str] | None = None,
) -> GivenRig:
    """Read RIG's Skeleton (and its motion or its skinned mesh) for an animation.

    Args:
        path: a UsdSkel asset.
        time_codes: ANIM's time codes: RIG's SkelAnimation must cover them when
            ``motion`` (values between two samples are UsdSkel's interpolation).
        parameter: the option RIG came from, named in error messages.
        motion: read the animation at ``time_codes`` (needs a SkelAnimation).
        mesh: read the skinned mesh (its weights, rest points and raw values).
        up_axis, meters_per_unit: ANIM's; RIG is brought into them.
        mesh_paths: with ``mesh``, read these skinned meshes of RIG (the meshes of a
            production ANIM, by their prim paths; one Skeleton), concatenated in order.

    Raises:
        InputError: no stage, no (or several) Skeletons, no SkelAnimation or one
            that does not cover ``time_codes``, no skinned mesh; nothing else is read.
    """
    where = str(path)
    try:
        stage = Usd.Stage.Open(where)
    except Tf.ErrorException:
        stage = None
    if stage is None:
        raise InputError(f"`{parameter}` cannot be opened as a USD stage", where)
    codes = np.asarray(time_codes, dtype=np.float64).reshape(-1)
    mesh_prim, others = None, []
    if mesh and mesh_paths:
        prims = [stage.GetPrimAtPath(p) for p in mesh_paths]
        missing = [p for p, prim in zip(mesh_paths, prims) if not prim or not prim.IsA(UsdGeom.Mesh)]
        if missing:
            raise InputError(f"`{parameter}` has no mesh at {missing[0]} (the animation's meshes must be there)", where)
        mesh_prim, others = prims[0], prims[1:]
    elif mesh:
        try:
            mesh_prim = skinned_mesh(stage, None, where)
        except InputError as exc:
            raise InputError(f"`{parameter}` has no usable skinned mesh: {exc.args[0]}", where) from None
    skel_prim, cache, root = _skeleton(stage, mesh_prim, parameter, where)
    skel_query = cache.GetSkelQuery(UsdSkel.Skeleton(skel_prim))
    if not skel_query:
        raise InputError(f"`{parameter}`: the Skeleton {skel_prim.GetPath()} is not valid", where)
    skel = UsdSkel.Skeleton(skel_prim)
    tokens = list(skel.GetJointsAttr().Get() or [])
    if not tokens:
        raise InputError(f"`{parameter}`: the Skeleton {skel_prim.GetPath()} has no joints", where)
    bind_raw = skel.GetBindTransformsAttr().Get()
    if bind_raw is None or len(bind_raw) != len(tokens):
        raise InputError(f"`{parameter}`: the Skeleton {skel_prim.GetPath()} has no bindTransforms for its joints",
                         where)  # fmt: skip
    rest_attr = skel.GetRestTransformsAttr()
    rest_raw = rest_attr.Get() if rest_attr.HasAuthoredValue() else None
    parents = np.asarray(skel_query.GetTopology().GetParentIndices(), dtype=np.int32)
    bind = np.swapaxes(np.asarray(bind_raw, dtype=np.float64).reshape(-1, 4, 4), -1, -2)
    names = [Tf.MakeValidIdentifier(str(t).rsplit("/", 1)[-1]) for t in tokens]
    change = _unit_change(stage, up_axis, meters_per_unit)
    xforms = UsdGeom.XformCache()
    to_world = []
    for t in codes:
        xforms.SetTime(Usd.TimeCode(float(t)))
        to_world.append(change @ np.array(xforms.GetLocalToWorldTransform(skel_prim), dtype=np.float64).T)
    rig = GivenRig(where, Skeleton(names, parents, bind), tokens, bind_raw, rest_raw, np.stack(to_world))
    if motion:
        _read_motion(rig, skel_query, codes, parameter, where)
    if mesh_prim is not None:
        rig.mesh = _read_mesh(mesh_prim, cache, skel_query, parameter, where)
    if others:
        meshes = [rig.mesh]
        for prim in others:
            bound = UsdSkel.BindingAPI(prim).GetInheritedSkeleton()
            if not bound or bound.GetPrim() != skel_prim:
                raise InputError(f"`{parameter}`: the mesh {prim.GetPath()} is not bound to the Skeleton "
                                 f"{skel_prim.GetPath()}", where)  # fmt: skip
            meshes.append(_read_mesh(prim, cache, skel_query, parameter, where))
        rig.mesh = _joined(meshes, [str(p) for p in mesh_paths])
    return rig


def _joined(meshes: list[RigMesh], paths: list[str]) -> RigMesh:
    """Several meshes of RIG as one (rows in order, faces offset), each one's raw values by path."""
    k = max(m.indices.shape[1] for m in meshes)

    def widen(a, fill):
        return np.pad(a, ((0, 0), (0, k - a.shape[1])), constant_values=fill)

    starts = np.cumsum([0] + [m.rest.shape[0] for m in meshes[:-1]])
    return RigMesh(
        rest=np.concatenate([m.rest for m in meshes]),
        indices=np.concatenate([widen(m.indices, 0) for m in meshes]).astype(np.int32),
        weights=np.concatenate([widen(m.weights, 0.0) for m in meshes]),
        face_counts=np.concatenate([m.face_counts for m in meshes]),
        face_indices=np.concatenate([m.face_indices + s for m, s in zip(meshes, starts)]),
        raws={p: m.raw for p, m in zip(paths, meshes)},
    )  # fmt: skip


def rig_mesh_paths(path: str | os.PathLike, anim) -> list[str] | None:
    """A production ANIM's mesh paths when RIG has a skinned mesh at the first of them (RIG is a
    result on the same asset: :func:`load_rig` reads its weights mesh by mesh), else ``None``
    (RIG's only skinned mesh is read)."""
    if not anim.parts:
        return None
    try:
        stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException:
        return None
    prim = stage.GetPrimAtPath(anim.parts[0].path) if stage else None
    if not prim or not prim.HasAPI(UsdSkel.BindingAPI):
        return None
    return [p.path for p in anim.parts]


def write_rig(result: Decomposition, path: str | os.PathLike, rig: GivenRig, *, kept: np.ndarray,
              mesh_points: np.ndarray | None, bind_at: np.ndarray, keep_mesh: bool) -> Path:  # fmt: skip
    """Write a result on RIG's joints as UsdSkel, atomically.

    Args:
        result: ANIM's result with ``skinning.rest`` in skeleton space,
            ``skinning.transforms`` skeleton-space skinning transforms [T, B + H]
            and ``skeleton`` RIG's joints followed by H helpers (parents set).
        path: the output file.
        rig: what :func:`load_rig` read.
        kept: [B] bool, joints whose animation is copied from RIG exactly.
        mesh_points: the output mesh's points (default: ``skinning.rest``).
        bind_at: [4, 4] skeleton space to the mesh's space at bind time
            (its inverse, transposed, is the mesh's geomBindTransform).
        keep_mesh: copy RIG's mesh points, geomBindTransform and weight primvars verbatim.

    Returns:
        The path written.
    """
    out = check_output_path(path, inputs=(result.animation.source, rig.path))
    stage, mesh_prim = author_skinned_stage(result)
    root = stage.GetDefaultPrim()
    skel = UsdSkel.Skeleton(root.GetChild("Skeleton"))
    codes = result.animation.time_codes
    clips = result.animation.clips
    # One SkelAnimation, or one per take (io/clips.py), each over its own frames.
    animations = [(UsdSkel.Animation(skel.GetPrim().GetChild(c.name)), range(c.start, c.stop)) for c in clips] or [
        (UsdSkel.Animation(skel.GetPrim().GetChild("Animation")), range(codes.size))]
    keep_rig_values(skel, animations, rig, result.skeleton, codes, kept)
    place_skeleton(skel, rig.to_world, codes)

    mesh = UsdGeom.Mesh(mesh_prim)
    binding = UsdSkel.BindingAPI(mesh_prim)
    if keep_mesh and rig.mesh is not None:
        copy_raw(mesh_prim, rig.mesh.raw)
    else:
        if mesh_points is not None:
            mesh.GetPointsAttr().Set(vec3f(mesh_points))
            mesh.GetExtentAttr().Set(extent(mesh_points))
        binding.GetGeomBindTransformAttr().Set(Gf.Matrix4d(np.linalg.inv(bind_at).T.tolist()))
    if not clips:  # takes share time codes: author_clips wrote one box around them all
        _world_extent(root, result, rig.to_world)
    export_stage(stage, out)
    return out


#: What a production output keeps verbatim of RIG's mesh (``weights_from``): its own points and
#: geomBindTransform are the production asset's.
WEIGHT_COPY = ("primvars:skel:jointIndices", "primvars:skel:jointWeights", "skel:joints")


def copy_raw(prim: Usd.Prim, raw: dict, names=None) -> None:
    """Author RIG's mesh values (``RigMesh.raw``, or only ``names`` of them) on ``prim``, verbatim."""
    for name, (value, meta) in raw.items():
        if names is not None and name not in names:
            continue
        attr = prim.GetAttribute(name)
        if not attr:
            attr = prim.CreateAttribute(name, meta["typeName"], custom=False)
        attr.Set(value)
        for key in ("interpolation", "elementSize"):
            if key in meta:
                attr.SetMetadata(key, meta[key])


def keep_rig_values(skel: UsdSkel.Skeleton, animations, rig: GivenRig, skeleton: Skeleton, codes: np.ndarray,
                    kept: np.ndarray) -> None:  # fmt: skip
    """RIG's own values on an authored Skeleton: its joint tokens (helpers and any joints after them
    appended as ``<parent token>/<name>``, or ``<name>`` for roots), bind and rest transforms as
    authored, and the kept joints' animation copied on every SkelAnimation.

    Args:
        skel: the Skeleton authored for ``skeleton`` (RIG's joints first).
        animations: ``[(SkelAnimation, range of frames)]``, one per take.
        codes: the time code of every frame.
        kept: [B] bool, RIG joints whose animation is copied exactly.
    """
    b = len(rig.joint_tokens)
    extra = []
    for j, p in enumerate(skeleton.parents[b:], start=b):
        name = skeleton.joint_names[j]
        extra.append(name if p < 0 else f"{rig.joint_tokens[p] if p < b else extra[p - b]}/{name}")
    tokens = Vt.TokenArray([*(str(t) for t in rig.joint_tokens), *extra])
    skel.GetJointsAttr().Set(tokens)
    for animation, frames in animations:
        animation.GetJointsAttr().Set(tokens)
        _copy_motion(animation, rig, codes[frames.start:frames.stop], np.asarray(kept, bool), frames.start)
    bind = list(rig.bind_raw) + list(skel.GetBindTransformsAttr().Get())[b:]
    skel.GetBindTransformsAttr().Set(Vt.Matrix4dArray(bind))
    if rig.rest_raw is not None:
        rest = list(rig.rest_raw) + list(skel.GetRestTransformsAttr().Get())[b:]
        skel.GetRestTransformsAttr().Set(Vt.Matrix4dArray(rest))


# ------------------------------------------------------------------- reading


def _skeleton(stage, mesh_prim, parameter, where):
    """The Skeleton to use: the mesh's, or the stage's only one; with a populated cache."""
    cache = UsdSkel.Cache()
    roots = [p for p in stage.Traverse() if p.IsA(UsdSkel.Root)]
    for r in roots:
        cache.Populate(UsdSkel.Root(r), Usd.PrimDefaultPredicate)
    if mesh_prim is not None:
        root = UsdSkel.Root.Find(mesh_prim)
        for binding in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate):
            if any(t.GetPrim() == mesh_prim for t in binding.GetSkinningTargets()):
                return binding.GetSkeleton().GetPrim(), cache, root
        raise InputError(f"`{parameter}`: the mesh {mesh_prim.GetPath()} is not bound to a Skeleton", where)
    skeletons = [p for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton)]
    if not skeletons:
        raise InputError(f"`{parameter}` has no Skeleton", where)
    if len(skeletons) > 1:
        raise InputError(f"`{parameter}` has {len(skeletons)} Skeletons; it must have one", where)
    prim = skeletons[0]
    root = UsdSkel.Root.Find(prim)
    if not root:
        raise InputError(f"`{parameter}`: the Skeleton {prim.GetPath()} is not under a SkelRoot", where)
    return prim, cache, root


def _unit_change(stage, up_axis: str, meters_per_unit: float) -> np.ndarray:
    """RIG's world to ANIM's: metersPerUnit scale and a Y-up / Z-up turn (column convention)."""
    scale = float(UsdGeom.GetStageMetersPerUnit(stage)) / float(meters_per_unit)
    change = np.diag([scale, scale, scale, 1.0])
    rig_z = str(UsdGeom.GetStageUpAxis(stage)).upper() == "Z"
    anim_z = str(up_axis).upper() == "Z"
    turn = np.eye(4)
    if rig_z and not anim_z:  # Z-up to Y-up: (x, y, z) -> (x, z, -y)
        turn[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
    elif anim_z and not rig_z:  # Y-up to Z-up: (x, y, z) -> (x, -z, y)
        turn[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
    return turn @ change


def _read_motion(rig: GivenRig, skel_query, codes, parameter, where) -> None:
    anim_query = skel_query.GetAnimQuery()
    skel_path = skel_query.GetSkeleton().GetPrim().GetPath()
    if not anim_query:
        raise InputError(f"`{parameter}`: the Skeleton {skel_path} has no SkelAnimation", where)
    samples = np.array(anim_query.GetJointTransformTimeSamples(), dtype=np.float64)
    if samples.size == 0:
        raise InputError(f"`{parameter}`: the SkelAnimation has no time samples, so no motion at the "
                         f"animation's time codes {codes.min():g}-{codes.max():g}", where)  # fmt: skip
    slack = 1e-6 * max(1.0, float(np.abs(samples).max()))
    outside = codes[(codes < samples.min() - slack) | (codes > samples.max() + slack)]
    if outside.size:
        raise InputError(f"`{parameter}`: the SkelAnimation covers time codes {samples.min():g}-{samples.max():g}, "
                         f"not the animation's {codes.min():g}-{codes.max():g}", where)  # fmt: skip
    animation = UsdSkel.Animation(anim_query.GetPrim())
    rig.animation_joints = [str(t) for t in (animation.GetJointsAttr().Get() or [])]
    j = len(rig.animation_joints)
    tr, ro, sc, skin = [], [], [], []
    for f, t in enumerate(codes):
        code = Usd.TimeCode(float(t))
        tr.append(_values(animation.GetTranslationsAttr().Get(code), (j, 3), np.float32, 0.0))
        ro.append(_values(animation.GetRotationsAttr().Get(code), (j, 4), np.float32, None))
        sc.append(_values(animation.GetScalesAttr().Get(code), (j, 3), np.float16, 1.0))
        m = np.asarray(skel_query.ComputeSkinningTransforms(code), dtype=np.float64).reshape(-1, 4, 4)
        skin.append(rig.to_world[f] @ np.swapaxes(m, -1, -2))
    rig.translations, rig.rotations, rig.scales = np.stack(tr), np.stack(ro), np.stack(sc)
    rig.transforms = np.stack(skin)


def _values(value, shape, dtype, fill) -> np.ndarray:
    if value is None or len(value) != shape[0]:
        if fill is None:  # rotations: identity (x, y, z, w)
            out = np.zeros(shape, dtype)
            out[:, 3] = 1.0
            return out
        return np.full(shape, fill, dtype)
    return np.asarray(value, dtype=dtype).reshape(shape)


def _read_mesh(prim, cache, skel_query, parameter, where) -> RigMesh:
    skinning_query = cache.GetSkinningQuery(prim)
    if not skinning_query:
        raise InputError(f"`{parameter}`: the mesh {prim.GetPath()} has no joint influences", where)
    geom = UsdGeom.Mesh(prim)
    points = np.asarray(geom.GetPointsAttr().Get(Usd.TimeCode.Default()), dtype=np.float64)
    bind = np.array(skinning_query.GetGeomBindTransform(), dtype=np.float64)  # row convention
    rest = points @ bind[:3, :3] + bind[3, :3]
    indices, weights = mesh_influences(skinning_query, skel_query, rest.shape[0])
    raw = {}
    for name in MESH_COPY:
        attr = prim.GetAttribute(name)
        if attr and attr.HasAuthoredValue():
            meta = {"typeName": attr.GetTypeName()}
            for key in ("interpolation", "elementSize"):
                if attr.HasAuthoredMetadata(key):
                    meta[key] = attr.GetMetadata(key)
            raw[name] = (attr.Get(Usd.TimeCode.Default()), meta)
    return RigMesh(
        rest=rest, indices=indices.astype(np.int32), weights=weights,
        face_counts=np.asarray(geom.GetFaceVertexCountsAttr().Get() or [], dtype=np.int32),
        face_indices=np.asarray(geom.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int32), raw=raw,
    )  # fmt: skip


# ------------------------------------------------------------------- writing


def _copy_motion(animation, rig: GivenRig, codes, kept: np.ndarray, first: int = 0) -> None:
    """RIG's own values for the kept joints, at every time code, over the solved ones
    (``first``: the index in RIG's values of the frame at ``codes[0]``)."""
    if rig.translations is None or not kept.any():
        return
    position = {t: i for i, t in enumerate(rig.animation_joints)}
    pairs = [(j, position[str(tok)]) for j, tok in enumerate(rig.joint_tokens) if kept[j] and str(tok) in position]
    if not pairs:
        return
    ours = np.array([p[0] for p in pairs])
    theirs = np.array([p[1] for p in pairs])
    attrs = (animation.GetTranslationsAttr(), animation.GetRotationsAttr(), animation.GetScalesAttr())
    kinds = ((Vt.Vec3fArray, rig.translations, np.float32), (Vt.QuatfArray, rig.rotations, np.float32),
             (Vt.Vec3hArray, rig.scales, np.float16))  # fmt: skip
    for f, t in enumerate(codes):
        code = Usd.TimeCode(float(t))
        for attr, (vt, values, dtype) in zip(attrs, kinds):
            current = np.array(attr.Get(code), dtype=dtype)
            current[ours] = values[first + f][theirs]
            attr.Set(vt.FromNumpy(np.ascontiguousarray(current)), code)


def place_skeleton(skel: UsdSkel.Skeleton, to_world: np.ndarray, codes) -> None:
    """RIG's skeleton space to the output Skeleton's parent space ([T, 4, 4]) as its transform (none when identity)."""
    if np.allclose(to_world, np.eye(4), rtol=0.0, atol=1e-12):
        return
    op = UsdGeom.Xformable(skel.GetPrim()).AddTransformOp()
    if np.allclose(to_world, to_world[0], rtol=0.0, atol=1e-12):
        op.Set(Gf.Matrix4d(to_world[0].T.tolist()))
        return
    for m, t in zip(to_world, codes):
        op.Set(Gf.Matrix4d(m.T.tolist()), Usd.TimeCode(float(t)))


def _world_extent(root: Usd.Prim, result: Decomposition, to_world: np.ndarray) -> None:
    """The SkelRoot's extent of the posed mesh in ANIM's world (the Skeleton may be moved)."""
    sk = result.skinning
    rest_h = np.concatenate([sk.rest, np.ones((sk.vertex_count, 1))], axis=1)
    indices = sk.indices.clip(0, sk.bone_count - 1)
    attr = UsdGeom.Boundable(root).GetExtentAttr()
    for f, time in enumerate(result.animation.time_codes):
        blended = np.einsum("nk,nkij->nij", sk.weights, sk.transforms[f][indices, :3, :])
        posed = np.einsum("nij,nj->ni", blended, rest_h)
        world = posed @ to_world[f][:3, :3].T + to_world[f][:3, 3]
        attr.Set(extent(world), Usd.TimeCode(float(time)))

