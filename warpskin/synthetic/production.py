"""A DCC-like production stage around an animated mesh, for tests and benchmarks.

:func:`production_stage` writes what a DCC export looks like (every option
on by default)::

    /World                      Xform, defaultPrim, kind assembly
      Char                      Xform, kind component, assetInfo; translate + rotateY ops
                                authored as time samples only (root motion)
        Geo                     Xform; translate + (non-uniform) scale as time samples only
          body                  Mesh: the animation's points (default = rest, time samples), catmullClark,
                                creases, corners, a hole, orientation, normals (time-sampled),
                                primvars:st (faceVarying, indexed), displayColor, a custom attribute,
                                purpose, visibility, material binding (strongerThanDescendants),
                                GeomSubset "front" (materialBind family) bound to another material
          clothes               optional second animated Mesh: a patch of the body, pushed out
          Props                 optional Xform whose rotateY is animated (time samples only)
            crate               static-point Mesh: rigid transform animation
      Looks/BodyMaterial, Looks/FrontMaterial   UsdPreviewSurface materials (a relative texture path)
      Set/ground                a static prop
      Camera, Light             a camera (animated translate), a distant light

The body's own points are the input animation's (so its *local* space is
the plain sequence's space); world space adds Char's and Geo's transforms.
pxr is imported on first use (numpy otherwise).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..animation import MeshAnimation, triangulate


def vertex_normals(points: np.ndarray, face_counts: np.ndarray, face_indices: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals, shape [vertex_count, 3], float32 (unit, or zero for isolated vertices)."""
    tris = triangulate(face_counts, face_indices)
    p = np.asarray(points, np.float64)
    n = np.cross(p[tris[:, 1]] - p[tris[:, 0]], p[tris[:, 2]] - p[tris[:, 0]])
    out = np.zeros_like(p)
    for k in range(3):
        np.add.at(out, tris[:, k], n)
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return (out / np.where(length > 0, length, 1.0)).astype(np.float32)


def clothes_patch(anim: MeshAnimation, fraction: float = 0.25, offset: float = 0.01):
    """A second animated mesh made from the body: the faces of its top ``fraction`` (up axis),
    pushed out along the vertex normals by ``offset`` x the rest diagonal, frame by frame.

    Returns:
        (rest [M, 3], frames [T, M, 3], face_counts, face_indices) of the patch.
    """
    axis = 2 if str(anim.up_axis).upper() == "Z" else 1
    height = anim.rest[:, axis]
    keep = height >= np.quantile(height, 1.0 - fraction)
    starts = np.cumsum(anim.face_counts) - anim.face_counts
    faces = [anim.face_indices[s:s + c] for s, c in zip(starts, anim.face_counts)]
    chosen = [f for f in faces if keep[f].all()]
    used = np.unique(np.concatenate(chosen))
    remap = np.full(anim.vertex_count, -1, np.int64)
    remap[used] = np.arange(used.size)
    counts = np.array([f.size for f in chosen], np.int32)
    indices = remap[np.concatenate(chosen)].astype(np.int32)
    push = offset * anim.bbox_diagonal()

    def pushed(points):
        return points[used] + push * vertex_normals(points, anim.face_counts, anim.face_indices)[used]

    frames = np.stack([pushed(f) for f in anim.frames]).astype(np.float32)
    return pushed(anim.rest), frames, counts, indices


def production_stage(
    anim: MeshAnimation,
    path: str | os.PathLike,
    *,
    clothes: bool = True,
    rigid_prop: bool = True,
    scale: tuple[float, float, float] = (1.5, 1.0, 1.25),
    root_motion: float = 0.5,
) -> Path:
    """Write a production stage holding ``anim`` as ``/World/Char/Geo/body`` (layout above).

    Args:
        anim: the animation (its points become the body's local points).
        path: the ``.usda`` / ``.usdc`` file to write.
        clothes: add ``/World/Char/Geo/clothes``, a second animated mesh.
        rigid_prop: add ``/World/Char/Geo/Props/crate``, static points under an animated transform.
        scale: Geo's scale op (time samples only).
        root_motion: Char travels this many rest diagonals along x over the animation.

    Returns:
        The path written.
    """
    from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdLux, UsdShade, Vt

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if str(anim.up_axis).upper() == "Z" else UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, float(anim.meters_per_unit))
    stage.SetTimeCodesPerSecond(float(anim.time_codes_per_second))
    stage.SetStartTimeCode(float(anim.time_codes[0]))
    stage.SetEndTimeCode(float(anim.time_codes[-1]))
    times = [Usd.TimeCode(float(t)) for t in anim.time_codes]
    diag = anim.bbox_diagonal()
    center = 0.5 * (anim.rest.min(axis=0) + anim.rest.max(axis=0))

    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    Usd.ModelAPI(world).SetKind(Kind.Tokens.assembly)
    char = UsdGeom.Xform.Define(stage, "/World/Char")
    Usd.ModelAPI(char).SetKind(Kind.Tokens.component)
    Usd.ModelAPI(char).SetAssetName("horse")
    char.GetPrim().SetAssetInfoByKey("version", "1.0")
    move, turn = char.AddTranslateOp(), char.AddRotateYOp()
    count = len(times)
    for f, code in enumerate(times):
        move.Set(Gf.Vec3d(root_motion * diag * f / max(count - 1, 1), 0.0, 0.1 * diag), code)
        turn.Set(30.0, code)
    geo = UsdGeom.Xform.Define(stage, "/World/Char/Geo")
    shift, grow = geo.AddTranslateOp(), geo.AddScaleOp()
    for code in times:
        shift.Set(Gf.Vec3d(0.0, 0.05 * diag, 0.0), code)
        grow.Set(Gf.Vec3f(*scale), code)

    looks = UsdGeom.Scope.Define(stage, "/World/Looks")
    body_mtl = _material(stage, UsdShade, Sdf, "/World/Looks/BodyMaterial", (0.6, 0.4, 0.2), texture=True)
    front_mtl = _material(stage, UsdShade, Sdf, "/World/Looks/FrontMaterial", (0.1, 0.1, 0.8))
    del looks

    body = _mesh(stage, UsdGeom, Vt, "/World/Char/Geo/body", anim.rest, anim.frames, anim.face_counts,
                 anim.face_indices, times)  # fmt: skip
    body.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.catmullClark)
    body.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    first = anim.face_indices[: anim.face_counts[0]]
    body.CreateCreaseIndicesAttr(Vt.IntArray([int(first[0]), int(first[1])]))
    body.CreateCreaseLengthsAttr(Vt.IntArray([2]))
    body.CreateCreaseSharpnessesAttr(Vt.FloatArray([2.5]))
    body.CreateCornerIndicesAttr(Vt.IntArray([int(first[2])]))
    body.CreateCornerSharpnessesAttr(Vt.FloatArray([5.0]))
    body.CreateHoleIndicesAttr(Vt.IntArray([anim.face_count - 1]))
    body.CreatePurposeAttr(UsdGeom.Tokens.render)
    body.CreateVisibilityAttr(UsdGeom.Tokens.inherited)
    # faceVarying UVs, indexed: a planar projection, one value per distinct vertex.
    primvars = UsdGeom.PrimvarsAPI(body)
    span = np.maximum(anim.rest.max(axis=0) - anim.rest.min(axis=0), 1e-12)
    uv = ((anim.rest - anim.rest.min(axis=0)) / span)[:, [0, 2 if str(anim.up_axis).upper() != "Z" else 1]]
    st = primvars.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    st.Set(Vt.Vec2fArray.FromNumpy(uv.astype(np.float32)))
    st.SetIndices(Vt.IntArray.FromNumpy(anim.face_indices.astype(np.int32)))
    colour = primvars.CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.vertex)
    colour.Set(Vt.Vec3fArray.FromNumpy(np.tile(np.float32([[0.6, 0.4, 0.2]]), (anim.vertex_count, 1))))
    tag = body.GetPrim().CreateAttribute("userProperties:tag", Sdf.ValueTypeNames.String, custom=True)
    tag.Set("hero")
    body.GetPrim().SetDocumentation("the hero's body")
    UsdShade.MaterialBindingAPI.Apply(body.GetPrim()).Bind(
        body_mtl, bindingStrength=UsdShade.Tokens.strongerThanDescendants)
    front = UsdGeom.Subset.Define(stage, "/World/Char/Geo/body/front")
    front.CreateElementTypeAttr(UsdGeom.Tokens.face)
    front.CreateFamilyNameAttr(UsdShade.Tokens.materialBind)
    front.CreateIndicesAttr(Vt.IntArray.FromNumpy(np.arange(min(10, anim.face_count), dtype=np.int32)))
    UsdShade.MaterialBindingAPI.Apply(front.GetPrim()).Bind(front_mtl)
    UsdGeom.Subset.SetFamilyType(body, UsdShade.Tokens.materialBind, UsdGeom.Tokens.nonOverlapping)

    if clothes:
        rest, frames, counts, indices = clothes_patch(anim)
        cloth = _mesh(stage, UsdGeom, Vt, "/World/Char/Geo/clothes", rest, frames, counts, indices, times)
        cloth.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        UsdShade.MaterialBindingAPI.Apply(cloth.GetPrim()).Bind(front_mtl)
    if rigid_prop:
        props = UsdGeom.Xform.Define(stage, "/World/Char/Geo/Props")
        spin = props.AddRotateYOp()
        for f, code in enumerate(times):
            spin.Set(360.0 * f / max(count, 1), code)
        box = 0.05 * diag * (np.array([[i >> 0 & 1, i >> 1 & 1, i >> 2 & 1] for i in range(8)], float) - 0.5)
        quads = np.array([0, 2, 3, 1, 4, 5, 7, 6, 0, 1, 5, 4, 2, 6, 7, 3, 0, 4, 6, 2, 1, 3, 7, 5], np.int32)
        crate = UsdGeom.Mesh.Define(stage, "/World/Char/Geo/Props/crate")
        crate.AddTranslateOp().Set(Gf.Vec3d(*(center + [0.3 * diag, 0.3 * diag, 0.0])))
        crate.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(box.astype(np.float32)))
        crate.CreateFaceVertexCountsAttr(Vt.IntArray([4] * 6))
        crate.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(quads))
        crate.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([box.min(0), box.max(0)]).astype(np.float32)))

    ground = UsdGeom.Mesh.Define(stage, "/World/Set/ground")
    g = 2.0 * diag
    ground.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(-g, 0, -g), Gf.Vec3f(g, 0, -g), Gf.Vec3f(g, 0, g), Gf.Vec3f(-g, 0, g)]))
    ground.CreateFaceVertexCountsAttr(Vt.IntArray([4]))
    ground.CreateFaceVertexIndicesAttr(Vt.IntArray([0, 3, 2, 1]))
    camera = UsdGeom.Camera.Define(stage, "/World/Camera")
    dolly = camera.AddTranslateOp()
    for f, code in enumerate(times):
        dolly.Set(Gf.Vec3d(0.0, 0.3 * diag, 3.0 * diag + 0.01 * diag * f), code)
    camera.CreateFocalLengthAttr(35.0)
    UsdLux.DistantLight.Define(stage, "/World/Light").CreateIntensityAttr(3.0)
    stage.GetRootLayer().Save()
    return Path(path)


def _mesh(stage, UsdGeom, Vt, path, rest, frames, counts, indices, times):
    """A mesh with default (rest) points, points/normals/extent time samples and its faces."""
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.asarray(counts, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(indices, np.int32)))
    points, normals, extent = mesh.CreatePointsAttr(), mesh.CreateNormalsAttr(), mesh.CreateExtentAttr()
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    points.Set(Vt.Vec3fArray.FromNumpy(np.asarray(rest, np.float32)))
    normals.Set(Vt.Vec3fArray.FromNumpy(vertex_normals(rest, counts, indices)))
    for frame, code in zip(frames, times):
        points.Set(Vt.Vec3fArray.FromNumpy(np.asarray(frame, np.float32)), code)
        normals.Set(Vt.Vec3fArray.FromNumpy(vertex_normals(frame, counts, indices)), code)
        extent.Set(Vt.Vec3fArray.FromNumpy(np.stack([frame.min(0), frame.max(0)]).astype(np.float32)), code)
    return mesh


def _material(stage, UsdShade, Sdf, path, colour, texture=False):
    """A UsdPreviewSurface material (with a relative texture path when ``texture``)."""
    material = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(colour)
    if texture:
        tex = UsdShade.Shader.Define(stage, f"{path}/Texture")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath("./textures/body.png"))
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return material
