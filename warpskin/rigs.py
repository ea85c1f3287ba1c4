"""Existing rigs, file to file: ``decompose ANIM --skeleton-from RIG`` / ``--weights-from RIG``.

:func:`decompose_with_rig` is what :func:`warpskin.pipeline.decompose_file`
runs when the job names a RIG:

* ``skeleton_from``: RIG's joints, hierarchy, bind/rest transforms and
  animation are kept exactly; the weights are solved
  (:func:`warpskin.ssdr.given.fit_rig`). ``lock_joints`` keeps only the
  matching joints fixed (the others solved, held to their parents);
  ``add_bones`` adds free helper joints ``helper_00``... under the RIG joint
  each moves with most.
* ``weights_from``: RIG's skinned mesh and its weights are kept exactly; the
  joints' motion is solved for every frame of ANIM
  (:func:`warpskin.ssdr.given.fit_transforms`), joint-local in RIG's hierarchy.

ANIM read as a production stage (``animation.parts``) is solved in its
SkelRoot's space and written in the production layout
(:func:`warpskin.io.usd_production.write_production`, ``--layer`` too), the
Skeleton under the SkelRoot carrying RIG's placement relative to it.

The solve runs in ANIM's world space; RIG's skeleton space reaches it through
the Skeleton prim's transform (and the unit and axis change), which the
output's Skeleton carries, so joint values stay RIG's own (see
:mod:`warpskin.io.rigs`).
"""

from __future__ import annotations

import fnmatch
from dataclasses import replace

import numpy as np

from .errors import InputError
from .model import Decomposition, Skeleton, Skinning
from .report import RigReport


def lock_mask(joint_paths: list[str], patterns) -> np.ndarray:
    """Joints matching any ``fnmatch`` pattern (on the joint's name or its whole path), [B] bool.

    Raises:
        InputError: a pattern that matches no joint (named with ``lock_joints``).
    """
    names = [p.rsplit("/", 1)[-1] for p in joint_paths]
    mask = np.zeros(len(joint_paths), bool)
    for pattern in patterns:
        hit = np.array([fnmatch.fnmatchcase(n, pattern) or fnmatch.fnmatchcase(p, pattern)
                        for n, p in zip(names, joint_paths)], dtype=bool)  # fmt: skip
        if not hit.any():
            raise InputError(f"`lock_joints` pattern {pattern!r} matches no joint of the rig")
        mask |= hit
    return mask


def kept_motion(locked: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """Joints whose RIG animation can be copied verbatim: locked, and so is every ancestor
    (a locked joint under a solved parent keeps its world motion, written anew)."""
    kept = np.asarray(locked, bool).copy()
    for j, p in enumerate(np.asarray(parents).reshape(-1)):
        if p >= 0 and not kept[p]:
            kept[j] = False
    return kept


def decompose_with_rig(job, anim, out, *, callback=None) -> RigReport:
    """Solve ANIM on the RIG that ``job`` names and write ``out``; returns the report.

    Args:
        job: a resolved :class:`~warpskin.pipeline.DecomposeJob` with
            ``skeleton_from`` or ``weights_from``.
        anim: ANIM, loaded.
        out: the checked output path.
        callback: ``callback(iteration, e_rms)`` after every round.

    Raises:
        InputError: a RIG without a Skeleton, without motion at ANIM's time codes
            (``skeleton_from``), with another vertex count (``weights_from``), or a
            ``lock_joints`` pattern that matches nothing; nothing is written.
    """
    from .io.rigs import load_rig, rig_mesh_paths, write_rig
    from .ssdr.given import fit_rig, fit_transforms
    from .ssdr.solver import bone_centers

    parameter = "skeleton_from" if job.skeleton_from else "weights_from"
    path = job.skeleton_from or job.weights_from
    rig = load_rig(path, anim.time_codes, parameter=parameter, motion=bool(job.skeleton_from),
                   mesh=bool(job.weights_from), up_axis=anim.up_axis, meters_per_unit=anim.meters_per_unit,
                   mesh_paths=rig_mesh_paths(path, anim) if job.weights_from else None)  # fmt: skip
    production = bool(anim.parts)
    if production and anim.to_world is not None:
        # A production stage is solved in its SkelRoot's space: RIG's skeleton is taken there too.
        to_root = np.linalg.inv(anim.to_world)
        rig.to_world = to_root @ rig.to_world
        if rig.transforms is not None:
            rig.transforms = to_root[:, None] @ rig.transforms
    skel = rig.skeleton
    b = skel.joint_count
    w0 = rig.to_world[0]
    w0_inv = np.linalg.inv(w0)
    parents = np.asarray(skel.parents, np.int32)
    hierarchy = parents if (parents >= 0).any() else None
    joints_world = (w0 @ skel.bind_transforms)[:, :3, 3]
    options = dict(iterations=job.iterations, device=job.device, callback=callback)
    if job.skeleton_from:
        locked = lock_mask(rig.joint_paths(), job.lock_joints) if job.lock_joints else np.ones(b, bool)
        fit = fit_rig(anim, rig.transforms @ w0_inv, locked=locked, add_bones=job.add_bones, parents=hierarchy,
                      joint_positions=joints_world, max_influences=job.max_influences, tolerance=job.tolerance,
                      seed=job.seed, **options)  # fmt: skip
        world, indices, weights = fit.skinning.transforms, fit.skinning.indices, fit.skinning.weights
        helper_parents, report = fit.helper_parents, fit.report
        rest_skel = anim.rest @ w0_inv[:3, :3].T + w0_inv[:3, 3]
        mesh_points, kept = anim.rest, kept_motion(locked, parents)
    else:
        mesh = rig.mesh
        if mesh.rest.shape[0] != anim.vertex_count:
            raise InputError(f"`weights_from` has {mesh.rest.shape[0]} vertices but the animation has "
                             f"{anim.vertex_count}: the vertex count and order must match", path)  # fmt: skip
        rest_world = mesh.rest @ w0[:3, :3].T + w0[:3, 3]
        world, report = fit_transforms(replace(anim, rest=rest_world), mesh.indices, mesh.weights, parents=hierarchy,
                                       joint_positions=joints_world, **options)  # fmt: skip
        indices, weights = mesh.indices, mesh.weights
        helper_parents = np.zeros(0, np.int32)
        rest_skel, mesh_points, kept = mesh.rest, None, np.zeros(b, bool)
    # Back to RIG's skeleton space: S(t) = inverse(to_world(t)) M(t) to_world(0).
    skinning = Skinning(rest_skel, indices, weights, np.linalg.inv(rig.to_world)[:, None] @ world @ w0)
    skeleton = _with_helpers(skel, helper_parents, bone_centers(skinning))
    report = replace(report, rig=str(path), joints_unchanged=bool(kept.all()) if job.skeleton_from else False)
    result = Decomposition(replace(anim, rest=rest_skel), skinning, skeleton, report)
    if production:
        from .io.usd_production import write_production
        from .kernels.playback import world_errors_of
        from .metrics import world_report

        rest_root = anim.rest if job.skeleton_from else mesh.rest @ w0[:3, :3].T + w0[:3, 3]
        in_root = Decomposition(anim, Skinning(rest_root, indices, weights, world), skeleton, report)
        report = world_report(in_root, errors=world_errors_of(in_root, job.device))
        write_production(replace(result, report=report), out, layer=job.layer, rig=rig, kept=kept,
                         rigid_skeletons=job.rigid_skeletons)  # fmt: skip
        return report
    write_rig(result, out, rig, kept=kept, mesh_points=mesh_points, bind_at=w0, keep_mesh=bool(job.weights_from))
    return report


def _with_helpers(skel: Skeleton, helper_parents: np.ndarray, centers: np.ndarray) -> Skeleton:
    """RIG's joints (names made unique for the writer's checks) and helpers ``helper_00``... at
    their bones' rest centroids, each under the RIG joint it moves with most."""
    b = skel.joint_count
    names, seen = [], set()
    for name in skel.joint_names:
        unique, n = name, 1
        while unique in seen:
            unique, n = f"{name}_{n}", n + 1
        seen.add(unique)
        names.append(unique)
    count = len(helper_parents)
    width = max(2, len(str(max(count - 1, 0))))
    names += [f"helper_{h:0{width}d}" for h in range(count)]
    bind = np.concatenate([skel.bind_transforms, np.tile(np.eye(4), (count, 1, 1))])
    bind[b:, :3, 3] = centers[b:]
    parents = np.concatenate([skel.parents, np.asarray(helper_parents, np.int32)]).astype(np.int32)
    return Skeleton(names, parents, bind)
