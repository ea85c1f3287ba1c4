"""Given rigs: weights for given transforms, transforms for given weights,
locked bones plus free helper bones (DESIGN.md, "Given rigs").

Arrays in, arrays out, like :func:`warpskin.decompose`:

* :func:`fit_weights` - K-sparse weights (non-negative, summing to one,
  smoothed over the rigidness Laplacian) for bone transforms that are kept
  exactly: a skinned mesh for an existing skeleton's motion.
* :func:`fit_transforms` - per-frame rigid bone motion for weights that are
  kept exactly, with a mask of locked bones (their given transforms stay) and,
  for a hierarchy, joint constraints that hold children to their parents: a
  new take for an existing skinned character.
* :func:`fit_rig` - both at once: the given bones locked (all, or a mask),
  ``add_bones`` free helper bones seeded where the locked rig fits worst, and
  all the weights solved; helpers get the given bone they move with most.

Every transform here is a *skinning* transform (``Skinning.transforms``:
rest points to posed points, column vectors) in the animation's own space;
the file side (which joints, which spaces) is :mod:`warpskin.rigs`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import warp as wp

from ..animation import MeshAnimation
from ..device import init_warp
from ..errors import InputError, SolveError
from ..kernels.common import skin_errors
from ..metrics import e_rms_from_sum, stats_from_sums
from ..model import Skinning
from ..problem import from_world, to_world, upload
from ..report import RigReport
from .kernels_smoothness import rigidness_weights
from .joints import JointConstraints
from .steps import TransformFitter, WeightStep
from .subspace import build_subspace

#: ``callback(iteration, e_rms)`` after every round.
ProgressCallback = Callable[[int, float], None]


@dataclass
class RigFit:
    """What :func:`fit_rig` gives back.

    Attributes:
        skinning: weights over the given bones then the helpers, and every
            bone's transforms (the locked ones exactly as given), world units.
        helper_parents: per helper, the given bone it moves with most, [add_bones] int32.
        report: the figures (:class:`~warpskin.report.RigReport`).
    """

    skinning: Skinning
    helper_parents: np.ndarray
    report: RigReport


def fit_weights(
    anim: MeshAnimation,
    transforms: np.ndarray,
    *,
    max_influences: int = 4,
    iterations: int = 10,
    tolerance: float = 1e-4,
    smoothness: float = 1e-4,
    device: str = "cpu",
    global_candidates: int = 8,
    screen_rank: int = 12,
    callback: ProgressCallback | None = None,
) -> tuple[Skinning, RigReport]:
    """K-sparse skinning weights for the given bone transforms, which are kept exactly.

    Args:
        anim: the animation; ``anim.rest`` is the pose the transforms apply to.
        transforms: skinning transforms [T, B, 4, 4] (column vectors, world units),
            one per frame of ``anim``.
        max_influences: K, the most bones per vertex.
        iterations: most weight rounds (each refines the candidates and the smoothing).
        tolerance: stop when a round lowers the squared error by less than this fraction.
        smoothness: omega of the rigidness-Laplacian smoothing (0: none), as in
            :func:`warpskin.extract_skeleton`.
        device: Warp device.
        global_candidates: per vertex, this many best single-bone fits over all bones
            join its candidates.
        screen_rank: trajectory-subspace directions used to rank bones.
        callback: ``callback(iteration, e_rms)`` after every round.

    Returns:
        (skinning with ``transforms`` the given ones, report).
    """
    fit = fit_rig(
        anim, transforms, locked=None, add_bones=0, max_influences=max_influences, iterations=iterations,
        tolerance=tolerance, smoothness=smoothness, device=device, global_candidates=global_candidates,
        screen_rank=screen_rank, callback=callback,
    )  # fmt: skip
    return fit.skinning, fit.report


def fit_transforms(
    anim: MeshAnimation,
    indices: np.ndarray,
    weights: np.ndarray,
    *,
    transforms: np.ndarray | None = None,
    locked: np.ndarray | None = None,
    parents: np.ndarray | None = None,
    joint_positions: np.ndarray | None = None,
    joint_weight: float = 0.5,
    iterations: int = 40,
    tolerance: float = 1e-7,
    sweeps: int = 2,
    device: str = "cpu",
    callback: ProgressCallback | None = None,
) -> tuple[np.ndarray, RigReport]:
    """Rigid per-frame bone transforms for the given weights, which are kept exactly.

    Args:
        anim: the animation; ``anim.rest`` is the rest pose the weights belong to.
        indices, weights: sparse weights [N, K] (rows non-negative, summing to one).
        transforms: [T, B, 4, 4] starting transforms, and the values of the locked
            bones (required when ``locked`` has any); default: every bone starts
            from the rigid fit of the vertices it dominates.
        locked: [B] bool, bones whose ``transforms`` are kept exactly.
        parents: [B] parent bone (-1 for roots): joint constraints hold bone j's
            joint ``joint_positions[j]`` (rest, world units) where its parent takes it.
        joint_positions: [B, 3] rest joint positions (needed with ``parents``).
        joint_weight: lambda of the joint constraints, in vertices' worth of the
            average bone's weight.
        iterations: most rounds of Gauss-Seidel sweeps.
        tolerance: stop when a round lowers the squared error by less than this fraction.
        sweeps: Gauss-Seidel sweeps over the bones per round.
        device: Warp device.
        callback: ``callback(iteration, e_rms)`` after every round.

    Returns:
        (transforms [T, B, 4, 4] world units, report). Bones no vertex uses keep
        their starting transforms (their parent's motion when there is no start).
    """
    started = time.perf_counter()
    anim.validate(frames=False)  # the frames: checked by upload()
    indices = np.ascontiguousarray(indices, dtype=np.int32)
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    n, t_count = anim.vertex_count, anim.frame_count
    if indices.shape != weights.shape or indices.ndim != 2 or indices.shape[0] != n:
        raise InputError(f"the weights have shape {weights.shape} but the mesh has {n} vertices")
    bones = _bone_count(indices, weights, transforms, locked, parents)
    mask = _mask(locked, bones)
    if mask.any() and transforms is None:
        raise InputError("locked bones need their `transforms`")
    dev = init_warp(device)
    with wp.ScopedDevice(dev):
        data = upload(anim, dev)
        fitter = TransformFitter(data, bones)
        idx_d = wp.array(np.where(weights > 0, indices, 0).astype(np.int32), dtype=wp.int32, device=dev)
        w_d = wp.array(weights, dtype=wp.float64, device=dev)
        if transforms is None:
            start = _dominant_fits(anim, data, indices, weights, bones, fitter, dev)
        else:
            start = from_world(_check_transforms(transforms, t_count, bones), data.center, data.scale)
        m = wp.array(start, dtype=wp.mat44d, device=dev)
        locked_d = wp.array(mask.astype(np.int32), dtype=wp.int32, device=dev)
        joints = _joints(parents, joint_positions, weights, indices, bones, joint_weight, data)
        fitter.moments(idx_d, w_d, bones)
        history, previous, rounds = [], None, 0
        for it in range(max(int(iterations), 1)):
            fitter.update(m, sweeps, joints, locked=locked_d)
            sq = float(skin_errors(data.frames, data.rest, idx_d, w_d, m)[0].sum())
            e = e_rms_from_sum(sq, n, t_count)
            if not np.isfinite(e):
                raise SolveError(f"the transform solve diverged at round {it + 1}")
            history.append(e)
            rounds = it + 1
            if callback is not None:
                callback(rounds, e)
            if previous is not None and previous - sq <= tolerance * previous:
                break
            previous = sq
        solved = m.numpy()
    if transforms is None:
        solved = _follow_parents(solved, weights, indices, bones, parents)
    world = to_world(solved, data.center, data.scale)
    if mask.any():
        world[:, mask] = np.asarray(transforms, dtype=np.float64)[:, mask]
    report = _report(anim, Skinning(anim.rest, indices, weights, world), data, dev, history, rounds, tolerance,
                     started, mode="transforms", locked=int(mask.sum()), helpers=0, smoothness=0.0)  # fmt: skip
    return world, report


def fit_rig(
    anim: MeshAnimation,
    transforms: np.ndarray,
    *,
    locked: np.ndarray | None = None,
    add_bones: int = 0,
    parents: np.ndarray | None = None,
    joint_positions: np.ndarray | None = None,
    joint_weight: float = 0.5,
    max_influences: int = 4,
    iterations: int = 30,
    tolerance: float = 1e-4,
    smoothness: float = 1e-4,
    sweeps: int = 2,
    device: str = "cpu",
    seed: int = 0,
    global_candidates: int = 8,
    screen_rank: int = 12,
    callback: ProgressCallback | None = None,
) -> RigFit:
    """Weights for given bones, some (or all) locked, plus ``add_bones`` free helper bones.

    Locked bones keep ``transforms`` exactly; unlocked given bones start from
    theirs and are solved (held to their parents by joint constraints when
    ``parents`` is given); helpers are seeded where the locked rig fits worst
    (the rigid fit of the worst vertex's neighbourhood) and solved. Weights
    over all bones are solved every round (see :func:`fit_weights`).

    Args:
        anim: the animation; ``anim.rest`` is the pose the transforms apply to.
        transforms: the given bones' skinning transforms [T, B, 4, 4], world units.
        locked: [B] bool (default: every given bone locked).
        add_bones: N, free helper bones appended after the B given ones.
        parents, joint_positions, joint_weight: joint constraints of the given
            bones (as in :func:`fit_transforms`).
        max_influences, smoothness, global_candidates, screen_rank: as in :func:`fit_weights`.
        iterations: most rounds (with nothing free to solve: weight rounds).
        tolerance: stop when a round lowers the squared error by less than this fraction.
        sweeps: Gauss-Seidel sweeps per transform update.
        device: Warp device.
        seed: picks among equally bad seeds of the helpers (ties only).
        callback: ``callback(iteration, e_rms)`` after every round.

    Returns:
        A :class:`RigFit`.
    """
    started = time.perf_counter()
    anim.validate(frames=False)  # the frames: checked by upload()
    t_count, n = anim.frame_count, anim.vertex_count
    given = _check_transforms(transforms, t_count, None)
    b_given = given.shape[1]
    add = int(add_bones)
    if add < 0:
        raise InputError(f"`add_bones` must be 0 or more, got {add_bones}")
    bones = b_given + add
    if bones > n:
        raise InputError(f"{bones} bones for {n} vertices: `add_bones` is too large")
    k = int(min(max_influences, bones))
    if k < 1:
        raise InputError(f"`max_influences` must be at least 1, got {max_influences}")
    mask = np.concatenate([_mask(locked, b_given) if locked is not None else np.ones(b_given, bool),
                           np.zeros(add, bool)])  # fmt: skip
    free = not mask.all()
    dev = init_warp(device)
    with wp.ScopedDevice(dev):
        data = upload(anim, dev)
        subspace = build_subspace(data, keep=screen_rank)
        step = WeightStep(data, subspace, bones, k, extra_candidates=global_candidates, screen_rank=screen_rank)
        start = np.tile(np.eye(4), (t_count, bones, 1, 1))
        start[:, :b_given] = from_world(given, data.center, data.scale)
        m = wp.array(start, dtype=wp.mat44d, device=dev)
        alive = np.concatenate([np.ones(b_given, np.int32), np.zeros(add, np.int32)])
        alive_d = wp.array(alive, dtype=wp.int32, device=dev)
        history, seconds = [], []
        mark = time.perf_counter()
        # The given bones alone first: the fit the helpers are seeded from.
        sq = step.solve(m, screen=True, alive=alive_d)
        if add:
            start[:, b_given:] = _seed_helpers(anim, data, step.errors.numpy(), add, seed)
            m.assign(start)
            alive_d.assign(np.ones(bones, np.int32))
            sq = step.solve(m, screen=True, alive=alive_d)
        # Smoothing from the second round on: against the all-zero start it would only pull weights down.
        if smoothness > 0 and data.adj.shape[0] > 0:
            rest = data.rest.numpy()
            spread = float(np.mean(np.sum((rest - rest.mean(axis=0)) ** 2, axis=1)))
            rigidness_weights(data.frames, data.rest, data.adj_offsets, data.adj, smoothness * t_count * spread,
                              1e-3, out=step.neighbour_weights)  # fmt: skip
        fitter = TransformFitter(data, bones) if free else None
        locked_d = wp.array(mask.astype(np.int32), dtype=wp.int32, device=dev)
        joints = None
        if parents is not None and free:
            joints = _joints(np.concatenate([np.asarray(parents).reshape(-1), np.full(add, -1)]),
                             np.concatenate([joint_positions, np.zeros((add, 3))]), None, None, bones,
                             joint_weight, data)  # fmt: skip
        previous, rounds = None, 0
        for it in range(max(int(iterations), 1)):
            if it > 0:
                if fitter is not None:
                    fitter.moments(step.indices, step.weights, bones)
                    fitter.update(m, sweeps, joints, locked=locked_d)
                sq = step.solve(m, screen=True, alive=alive_d)
            e = e_rms_from_sum(sq, n, t_count)
            if not np.isfinite(e):
                raise SolveError(f"the solve diverged at round {it + 1} (non-finite error)")
            history.append(e)
            seconds.append(time.perf_counter() - mark)
            rounds = it + 1
            if callback is not None:
                callback(rounds, e)
            # |change|: the smoothing, switched on after the first round, may raise the data error.
            if (previous is not None and abs(previous - sq) <= tolerance * previous) or e < 1e-4:
                break
            previous = sq
        indices, weights, solved = step.indices.numpy(), step.weights.numpy(), m.numpy()
    world = to_world(solved, data.center, data.scale)
    keep = np.flatnonzero(mask[:b_given])
    world[:, keep] = given[:, keep]
    indices = np.where(weights > 0, indices, 0).astype(np.int32)
    skinning = Skinning(anim.rest.copy(), indices, weights, world)
    helper_parents = moved_with_most(world, skinning, b_given)
    report = _report(anim, skinning, data, dev, history, rounds, tolerance, started,
                     mode="rig" if (add or free) else "weights", locked=int(mask.sum()), helpers=add,
                     smoothness=float(smoothness), history_seconds=seconds)  # fmt: skip
    return RigFit(skinning, helper_parents, report)


def moved_with_most(transforms: np.ndarray, skinning: Skinning, given: int) -> np.ndarray:
    """Per bone from ``given`` on, the bone below ``given`` whose motion is closest to
    its own at its rest centroid (``sum_t |(M_th - M_tj) [c_h; 1]|^2``), [B - given] int32."""
    b = transforms.shape[1]
    if b <= given:
        return np.zeros(0, np.int32)
    flat_idx, flat_w = skinning.indices.reshape(-1), skinning.weights.reshape(-1)
    pts = np.repeat(skinning.rest, skinning.max_influences, axis=0)
    mass = np.bincount(flat_idx, weights=flat_w, minlength=b)
    sums = np.stack([np.bincount(flat_idx, weights=flat_w * pts[:, c], minlength=b) for c in range(3)], axis=1)
    centers = np.where(mass[:, None] > 0, sums / np.maximum(mass, 1e-300)[:, None], skinning.rest.mean(axis=0))
    out = np.zeros(b - given, np.int32)
    for h in range(given, b):
        c = np.append(centers[h], 1.0)
        moved = transforms[:, :, :3, :] @ c  # [T, B, 3]
        cost = np.sum((moved[:, :given] - moved[:, h, None]) ** 2, axis=(0, 2))
        out[h - given] = int(np.argmin(cost))
    return out


# ------------------------------------------------------------------- helpers


def _check_transforms(transforms, frames: int, bones: int | None) -> np.ndarray:
    m = np.asarray(transforms, dtype=np.float64)
    if m.ndim != 4 or m.shape[2:] != (4, 4) or m.shape[0] != frames or (bones is not None and m.shape[1] != bones):
        want = f"[{frames}, {bones if bones is not None else 'B'}, 4, 4]"
        raise InputError(f"`transforms` must have shape {want}, got {m.shape}")
    if m.shape[1] < 1:
        raise InputError("`transforms` has no bones")
    if not np.isfinite(m).all():
        raise InputError("`transforms` hold NaN or infinite values")
    return m


def _bone_count(indices, weights, transforms, locked, parents) -> int:
    for source in (transforms, locked, parents):
        if source is not None:
            shape = np.shape(source)
            return int(shape[1] if np.ndim(source) == 4 else shape[0])
    used = indices[weights > 0]
    return int(used.max()) + 1 if used.size else 1


def _mask(locked, bones: int) -> np.ndarray:
    if locked is None:
        return np.zeros(bones, bool)
    mask = np.asarray(locked, dtype=bool).reshape(-1)
    if mask.shape[0] != bones:
        raise InputError(f"`locked` has {mask.shape[0]} entries for {bones} bones")
    return mask


def _joints(parents, positions, weights, indices, bones, joint_weight, data):
    """Joint constraints of a hierarchy in normalised units (``None`` without parents)."""
    if parents is None:
        return None
    parents = np.asarray(parents, dtype=np.int64).reshape(-1)
    if positions is None:
        raise InputError("`parents` need their `joint_positions`")
    if (parents >= 0).sum() == 0 or joint_weight <= 0:
        return None
    positions = (np.asarray(positions, dtype=np.float64) - data.center) / data.scale
    if weights is not None:
        mass = np.bincount(indices.reshape(-1), weights=(weights**2).reshape(-1), minlength=bones)
        typical = float(mass[mass > 0].mean()) if (mass > 0).any() else 1.0
    else:
        typical = data.vertex_count / max(bones, 1) * 0.5
    lam = np.full(bones, joint_weight * typical)
    return JointConstraints.from_edges(bones, parents, positions, lam, data.device)


def _dominant_fits(anim, data, indices, weights, bones, fitter, dev) -> np.ndarray:
    """Every bone's rigid fit to the vertices it dominates (normalised units): a start
    that needs no given motion (one-hot weights make the Gauss-Seidel pass exact)."""
    best = np.take_along_axis(indices, np.argmax(weights, axis=1)[:, None], axis=1)
    one_idx = np.zeros_like(indices)
    one_idx[:, :1] = best
    one_w = np.zeros_like(weights)
    one_w[:, 0] = 1.0
    m = wp.array(np.tile(np.eye(4), (anim.frame_count, bones, 1, 1)), dtype=wp.mat44d, device=dev)
    fitter.moments(wp.array(one_idx, dtype=wp.int32, device=dev), wp.array(one_w, dtype=wp.float64, device=dev),
                   bones)  # fmt: skip
    fitter.update(m, 1)
    return m.numpy()


def _follow_parents(transforms, weights, indices, bones, parents) -> np.ndarray:
    """Bones no vertex uses (their fit is the identity) move with their parents."""
    if parents is None:
        return transforms
    used = np.zeros(bones, bool)
    used[indices[weights > 0]] = True
    out = transforms.copy()
    for j, p in enumerate(np.asarray(parents).reshape(-1)):
        if not used[j] and p >= 0:
            out[:, j] = out[:, p]
    return out


def _seed_helpers(anim: MeshAnimation, data, errors: np.ndarray, count: int, seed: int) -> np.ndarray:
    """``count`` helper transforms [T, count, 4, 4] (normalised units): each the rigid
    per-frame fit (Kabsch) of the rest-space neighbourhood of the worst-fitted vertex
    not yet covered by a helper."""
    rest = (anim.rest - data.center) / data.scale
    frames = (anim.frames.astype(np.float64) - data.center) / data.scale
    n = rest.shape[0]
    size = int(min(n, max(8, n // (2 * (count + 1)))))
    rng = np.random.default_rng(seed)
    score = np.asarray(errors, dtype=np.float64) + 1e-18 * rng.random(n)
    out = np.zeros((anim.frame_count, count, 4, 4))
    for h in range(count):
        worst = int(np.argmax(score))
        dist = np.sum((rest - rest[worst]) ** 2, axis=1)
        region = np.argpartition(dist, size - 1)[:size]
        out[:, h] = kabsch(rest[region], frames[:, region])
        score[region] = -1.0
    return out


def kabsch(rest: np.ndarray, posed: np.ndarray) -> np.ndarray:
    """Rigid [T, 4, 4] per frame taking ``rest`` [m, 3] best onto ``posed`` [T, m, 3] (least squares)."""
    p_bar = rest.mean(axis=0)
    q_bar = posed.mean(axis=1)
    h = np.einsum("tmi,mj->tij", posed - q_bar[:, None], rest - p_bar)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(u @ vt))
    u[:, :, 2] *= d[:, None]
    r = u @ vt
    out = np.tile(np.eye(4), (posed.shape[0], 1, 1))
    out[:, :3, :3] = r
    out[:, :3, 3] = q_bar - r @ p_bar
    return out


def _report(anim, skinning, data, dev, history, rounds, tolerance, started, *, mode, locked, helpers, smoothness,
            history_seconds=None) -> RigReport:  # fmt: skip
    """Figures of the result against the animation (world units, exact float64 skinning)."""
    with wp.ScopedDevice(dev):
        idx = wp.array(skinning.indices, dtype=wp.int32, device=dev)
        w = wp.array(skinning.weights, dtype=wp.float64, device=dev)
        m = wp.array(from_world(skinning.transforms, data.center, data.scale), dtype=wp.mat44d, device=dev)
        sq_sum, sq_max = skin_errors(data.frames, data.rest, idx, w, m)
    stats = stats_from_sums(sq_sum, float(np.sqrt(sq_max.max(initial=0.0))), anim.vertex_count, 1.0)
    return RigReport(
        e_rms=stats.e_rms, max_error=stats.max_error, frame_e_rms=[float(x) for x in stats.frame_e_rms],
        history=list(history), history_seconds=history_seconds, vertices=anim.vertex_count,
        frames=anim.frame_count, bones=skinning.bone_count, max_influences=skinning.max_influences,
        iterations=rounds, tolerance=tolerance, device=str(dev), seconds=time.perf_counter() - started,
        mode=mode, locked_bones=locked, helper_bones=helpers, smoothness=smoothness,
    )  # fmt: skip
