"""Rigid bone transforms per frame: Gauss-Seidel weighted absolute orientation.

For frame t and bone j, with the other bones fixed, the best rigid ``[R | T]``
fits ``w_ij M ṽ_i`` to the residual ``q_i = v'_ti - sum_{k != j} w_ik M_tk ṽ_i``
(Kabsch on weighted points). Its sums come from the moment tables:
``sum_i w_ij q_i ṽ_i^T = Y[t, j] - sum_{k != j} M_tk P[k, j]`` and ``P[j, j]``,
so the update costs O(B * neighbours) per frame, whatever the vertex count.
Frames are independent: one thread each on the CPU; on CUDA a warp each, its
lanes sharing out the neighbours' products (:func:`transform_schedule`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import warp as wp

from ..kernels.binaries import OPTIONS
from ..kernels.launch import launch, min_rows
from .joints import JointConstraints

wp.set_module_options(OPTIONS)

#: Most Newton steps of the polar factor before the SVD takes over (it settles in 5-8).
POLAR_STEPS = 16


@wp.func
def frobenius_sq(m: wp.mat33d) -> wp.float64:
    return wp.ddot(m, m)


@wp.func
def closest_rotation(h: wp.mat33d) -> wp.mat33d:
    """The rotation (det +1) that maximises ``tr(R^T h)``.

    Where ``det h`` is clearly positive that rotation is the orthogonal polar factor of h,
    found by scaled Newton steps ``X <- (g X + X^-T / g) / 2`` (Higham), a few 3x3 inverses:
    about a third of the cost of the SVD on the CPU. Near-singular or reflecting h, and any
    h the steps do not settle on, go through the SVD."""
    n2 = frobenius_sq(h)
    d = wp.determinant(h)
    if d > wp.float64(1e-9) * n2 * wp.sqrt(n2):
        x = h
        for it in range(POLAR_STEPS):
            xi = wp.inverse(x)
            g = wp.sqrt(wp.sqrt(frobenius_sq(xi) / frobenius_sq(x)))
            # One reciprocal and nine products: the nine divisions by g were a third of a
            # step's instructions on CUDA, where a float64 division is a dozen of them.
            xn = wp.float64(0.5) * (g * x + wp.transpose(xi) * (wp.float64(1.0) / g))
            step = frobenius_sq(xn - x)
            x = xn
            if step < wp.float64(1e-26):
                return x
    u = wp.mat33d()
    sigma = wp.vec3d()
    v = wp.mat33d()
    wp.svd3(h, u, sigma, v)
    r = u * wp.transpose(v)
    if wp.determinant(r) < wp.float64(0.0):
        m = int(0)
        if sigma[1] < sigma[m]:
            m = 1
        if sigma[2] < sigma[m]:
            m = 2
        for row in range(3):
            u[row, m] = -u[row, m]
        r = u * wp.transpose(v)
    return r


@wp.func
def linear_part(m: wp.mat44d) -> wp.mat33d:
    """The 3x3 block of a 4x4 transform."""
    return wp.mat33d(m[0, 0], m[0, 1], m[0, 2], m[1, 0], m[1, 1], m[1, 2], m[2, 0], m[2, 1], m[2, 2])


@wp.func
def compose(l: wp.mat33d, tr: wp.vec3d) -> wp.mat44d:
    """``[l | tr; 0 0 0 1]``."""
    return wp.mat44d(
        l[0, 0], l[0, 1], l[0, 2], tr[0],
        l[1, 0], l[1, 1], l[1, 2], tr[1],
        l[2, 0], l[2, 1], l[2, 2], tr[2],
        wp.float64(0.0), wp.float64(0.0), wp.float64(0.0), wp.float64(1.0),
    )  # fmt: skip


@wp.func
def rigid_from_moments(x: wp.mat44d, pjj: wp.mat44d, previous: wp.mat44d, proximal: wp.float64) -> wp.mat44d:
    """Best rigid transform from the cross moment ``x`` (3x4 in rows 0-2) and self moment ``pjj``."""
    s = pjj[3, 3]
    p_bar = wp.vec3d(pjj[0, 3], pjj[1, 3], pjj[2, 3]) / s
    q_bar = wp.vec3d(x[0, 3], x[1, 3], x[2, 3]) / s
    h = linear_part(x) - s * wp.outer(q_bar, p_bar)
    # A small pull towards the previous rotation picks it among the equally good
    # ones when the points are degenerate (one vertex, or all on a line).
    r = closest_rotation(h + (proximal * s) * linear_part(previous))
    return compose(r, q_bar - r * p_bar)


@wp.func
def rigid_about_pivot(
    x: wp.mat44d, pjj: wp.mat44d, o: wp.vec3d, p: wp.vec3d, previous: wp.mat44d, proximal: wp.float64
) -> wp.mat44d:
    """Best rigid transform that takes the rest point ``o`` exactly to ``p`` (a joint held
    by its parent): only the rotation is fitted, ``T = p - R o``. Same moments as
    :func:`rigid_from_moments`: ``H = sum_i w_i (q_i - w_i p)(v_i - o)^T``."""
    s = pjj[3, 3]
    wq = wp.vec3d(x[0, 3], x[1, 3], x[2, 3])
    wv = wp.vec3d(pjj[0, 3], pjj[1, 3], pjj[2, 3])
    h = linear_part(x) - wp.outer(wq, o) - wp.outer(p, wv) + s * wp.outer(p, o)
    r = closest_rotation(h + (proximal * s) * linear_part(previous))
    return compose(r, p - r * o)


@wp.func
def finish_bone(
    t: int,
    j: int,
    x: wp.mat44d,
    pjj: wp.mat44d,
    previous: wp.mat44d,
    joint_offsets: wp.array(dtype=wp.int32),
    joint_points: wp.array(dtype=wp.vec3d),
    joint_other: wp.array(dtype=wp.int32),
    joint_weight: wp.array(dtype=wp.float64),
    pivot_bone: wp.array(dtype=wp.int32),
    pivot_point: wp.array(dtype=wp.vec3d),
    proximal: wp.float64,
    transforms: wp.array2d(dtype=wp.mat44d),
) -> wp.mat44d:
    """Bone j's new transform at frame t from its cross moment ``x`` with the other bones' parts taken out."""
    # Joint constraints (skeleton extraction): joint o of bone j should land
    # where the bone across the joint takes it, M_tj o ~ M_tk o; each is one
    # more weighted correspondence in the absolute orientation.
    for e in range(joint_offsets[j], joint_offsets[j + 1]):
        o = joint_points[e]
        oh = wp.vec4d(o[0], o[1], o[2], wp.float64(1.0))
        target = wp.transform_point(transforms[t, joint_other[e]], o)
        lam = joint_weight[e]
        x = x + lam * wp.outer(wp.vec4d(target[0], target[1], target[2], wp.float64(0.0)), oh)
        pjj = pjj + lam * wp.outer(oh, oh)
    held = pivot_bone[j]
    if held >= 0:
        # Fixed lengths: the joint to the parent is where the parent takes it.
        o = pivot_point[j]
        p = wp.transform_point(transforms[t, held], o)
        return rigid_about_pivot(x, pjj, o, p, previous, proximal)
    return rigid_from_moments(x, pjj, previous, proximal)


@wp.func
def update_bone(
    t: int,
    j: int,
    frame_mom: wp.array2d(dtype=wp.mat44d),
    pair_mom: wp.array2d(dtype=wp.mat44d),
    neighbour_counts: wp.array(dtype=wp.int32),
    neighbours: wp.array2d(dtype=wp.int32),
    joint_offsets: wp.array(dtype=wp.int32),
    joint_points: wp.array(dtype=wp.vec3d),
    joint_other: wp.array(dtype=wp.int32),
    joint_weight: wp.array(dtype=wp.float64),
    pivot_bone: wp.array(dtype=wp.int32),
    pivot_point: wp.array(dtype=wp.vec3d),
    proximal: wp.float64,
    min_mass: wp.float64,
    transforms: wp.array2d(dtype=wp.mat44d),
):
    """Bone j's Gauss-Seidel update at frame t, the other bones as they are now."""
    pjj = pair_mom[j, j]
    if pjj[3, 3] > min_mass:
        x = frame_mom[t, j]
        # Four neighbours' products before their four subtractions: their loads go out together
        # rather than one neighbour's after the other's (on an H100 in blocks of 256, the
        # horse's transform update 0.854 -> 0.82 ms a round). The same subtractions in the same
        # order: x is bit for bit the one-at-a-time loop's.
        count = neighbour_counts[j]
        n = int(0)
        while n + 4 <= count:
            k0 = neighbours[j, n]
            k1 = neighbours[j, n + 1]
            k2 = neighbours[j, n + 2]
            k3 = neighbours[j, n + 3]
            y0 = transforms[t, k0] * pair_mom[k0, j]
            y1 = transforms[t, k1] * pair_mom[k1, j]
            y2 = transforms[t, k2] * pair_mom[k2, j]
            y3 = transforms[t, k3] * pair_mom[k3, j]
            x = x - y0
            x = x - y1
            x = x - y2
            x = x - y3
            n += 4
        while n < count:
            k = neighbours[j, n]
            x = x - transforms[t, k] * pair_mom[k, j]
            n += 1
        transforms[t, j] = finish_bone(t, j, x, pjj, transforms[t, j], joint_offsets, joint_points, joint_other,
                                       joint_weight, pivot_bone, pivot_point, proximal, transforms)  # fmt: skip


# On CUDA a thread is a frame (the horse: 48 threads), and the threads of one warp read the
# transforms of one bone at frames B matrices apart: every load is a transaction a thread. In
# blocks of 256 all of them sat on one SM, whose load unit served those transactions one after
# the other; blocks of 4 spread them over the SMs (the horse's round 0.854 -> 0.556 ms, the 1M
# case's 4.55 -> 2.03 ms on an H200, benchmarks/results/gpu_h200_s22; 1, 8, 16 and 32 were no
# better). Its own module, so that the block size goes with the kernel (the CPU ignores it).
@wp.kernel(module="unique", module_options={**OPTIONS, "block_dim": 4})
def _update_transforms(
    offset: int,
    frame_mom: wp.array2d(dtype=wp.mat44d),
    pair_mom: wp.array2d(dtype=wp.mat44d),
    neighbour_counts: wp.array(dtype=wp.int32),
    neighbours: wp.array2d(dtype=wp.int32),
    joint_offsets: wp.array(dtype=wp.int32),
    joint_points: wp.array(dtype=wp.vec3d),
    joint_other: wp.array(dtype=wp.int32),
    joint_weight: wp.array(dtype=wp.float64),
    pivot_bone: wp.array(dtype=wp.int32),
    pivot_point: wp.array(dtype=wp.vec3d),
    order: wp.array(dtype=wp.int32),
    sweeps: int,
    proximal: wp.float64,
    min_mass: wp.float64,
    transforms: wp.array2d(dtype=wp.mat44d),
):
    t = wp.tid() + offset
    bone_count = frame_mom.shape[1]
    for sweep in range(sweeps):
        for jj in range(bone_count):
            j = order[jj]  # parents before children where joints are held
            update_bone(t, j, frame_mom, pair_mom, neighbour_counts, neighbours, joint_offsets, joint_points,
                        joint_other, joint_weight, pivot_bone, pivot_point, proximal, min_mass, transforms)  # fmt: skip


#: Threads a frame in :func:`_update_transforms_lanes` (one warp).
FRAME_LANES = 32


# The CUDA schedule: a block of FRAME_LANES threads a frame. A bone's update is a chain of
# neighbour products (each a 4x4 product of two loads) and then the rotation fit; one thread a
# frame runs them one after the other, so on a small mesh (48 frames: 48 threads) the round
# waits on those loads in series. Here each lane takes one neighbour's product, the block
# shares the products through a shared table, and every lane subtracts them from x in
# neighbour order and fits the same rotation: bit for bit the one-thread sweep's operations,
# and every lane ends with the same transform. Every lane writes it (the same bits), so that
# each lane's own later reads of it need no barrier; a fill's barrier comes before any write of
# a bone's transform, after every lane's read of it as its previous value. On the CPU a block
# is one thread (Warp's CPU tiles), so the same kernel runs the sequential sweep there (tests).
@wp.kernel(module="unique", module_options={**OPTIONS, "block_dim": FRAME_LANES})
def _update_transforms_lanes(
    frame_mom: wp.array2d(dtype=wp.mat44d),
    pair_mom: wp.array2d(dtype=wp.mat44d),
    neighbour_counts: wp.array(dtype=wp.int32),
    neighbours: wp.array2d(dtype=wp.int32),
    joint_offsets: wp.array(dtype=wp.int32),
    joint_points: wp.array(dtype=wp.vec3d),
    joint_other: wp.array(dtype=wp.int32),
    joint_weight: wp.array(dtype=wp.float64),
    pivot_bone: wp.array(dtype=wp.int32),
    pivot_point: wp.array(dtype=wp.vec3d),
    order: wp.array(dtype=wp.int32),
    sweeps: int,
    proximal: wp.float64,
    min_mass: wp.float64,
    transforms: wp.array2d(dtype=wp.mat44d),
):
    t, lane = wp.tid()
    width = wp.block_dim()
    bone_count = frame_mom.shape[1]
    # Two shared tables, filled in turn: a fill ends in a barrier but does not start with
    # one, so a lane may fill the next table while another still reads the last one; with
    # two, it would have to be two fills ahead, past a barrier that the slow lane holds.
    table_a = wp.tile_zeros(shape=FRAME_LANES, dtype=wp.mat44d, storage="shared")
    table_b = wp.tile_zeros(shape=FRAME_LANES, dtype=wp.mat44d, storage="shared")
    fills = int(0)
    for sweep in range(sweeps):
        for jj in range(bone_count):
            j = order[jj]  # parents before children where joints are held
            pjj = pair_mom[j, j]
            if pjj[3, 3] > min_mass:  # the same for the whole block: every lane reaches the fills
                previous = transforms[t, j]
                x = frame_mom[t, j]
                count = neighbour_counts[j]
                # At least one fill a bone, even with no neighbours: its barrier keeps every
                # lane's read of `previous` before any lane's write of the new transform.
                start = int(0)
                while start == 0 or start < count:
                    y = wp.mat44d()
                    n = start + lane
                    if n < count:
                        k = neighbours[j, n]
                        y = transforms[t, k] * pair_mom[k, j]
                    if fills % 2 == 0:
                        wp.tile_assign(table_a, wp.tile(y, preserve_type=True))
                        for m in range(wp.min(width, count - start)):
                            x = x - wp.tile_extract(table_a, m)
                    else:
                        wp.tile_assign(table_b, wp.tile(y, preserve_type=True))
                        for m in range(wp.min(width, count - start)):
                            x = x - wp.tile_extract(table_b, m)
                    fills += 1
                    start += width
                transforms[t, j] = finish_bone(t, j, x, pjj, previous, joint_offsets, joint_points, joint_other,
                                               joint_weight, pivot_bone, pivot_point, proximal, transforms)  # fmt: skip


# Bones that share no vertex (every vertex on one bone: the clustering's fits, or K = 1) read no
# other bone in their Gauss-Seidel update, so each (frame, bone) gets a thread: bit for bit the
# sweep (the same operations on the same values), and on CUDA 48 x 30 threads for the horse
# rather than 48 running 30 updates each one after the other.
@wp.kernel(module="unique", module_options=dict(OPTIONS))
def _update_unshared(
    offset: int,
    frame_mom: wp.array2d(dtype=wp.mat44d),
    pair_mom: wp.array2d(dtype=wp.mat44d),
    proximal: wp.float64,
    min_mass: wp.float64,
    transforms: wp.array2d(dtype=wp.mat44d),
):
    t, j = wp.tid()
    t = t + offset
    pjj = pair_mom[j, j]
    if pjj[3, 3] > min_mass:
        transforms[t, j] = rigid_from_moments(frame_mom[t, j], pjj, transforms[t, j], proximal)


def update_unshared(frame_mom, pair_mom, transforms, sweeps: int = 1, proximal: float = 1e-7,
                    min_mass: float = 1e-12) -> wp.array:  # fmt: skip
    """:func:`update_transforms` for bones that share no vertex and no joint (the caller's
    promise: every vertex on one bone), a thread a (frame, bone); the same transforms bit for bit."""
    bone_count = frame_mom.shape[1]
    if bone_count == 0 or transforms.shape[0] == 0:
        return transforms
    for _ in range(sweeps):
        launch(_update_unshared, dim=(transforms.shape[0], bone_count),
               inputs=[frame_mom, pair_mom, proximal, min_mass, transforms], device=transforms.device,
               min_chunk=min_rows(bone_count, 64))  # fmt: skip
    return transforms


@wp.kernel
def _bone_levels(
    neighbour_counts: wp.array(dtype=wp.int32),
    neighbours: wp.array2d(dtype=wp.int32),
    joint_offsets: wp.array(dtype=wp.int32),
    joint_other: wp.array(dtype=wp.int32),
    pivot_bone: wp.array(dtype=wp.int32),
    order: wp.array(dtype=wp.int32),
    position: wp.array(dtype=wp.int32),
    level: wp.array(dtype=wp.int32),
    level_offsets: wp.array(dtype=wp.int32),
    level_bones: wp.array(dtype=wp.int32),
):
    # One thread: the wavefront of the Gauss-Seidel order. A bone's level is one more
    # than the highest level among the bones it reads (neighbours, joints, its pivot)
    # that come before it in `order`; bones of one level read none of each other, so
    # running a level at once gives bit for bit the sequential sweep. Levels past the
    # last bucket share it, run in `order` by one thread a frame (still exact).
    bone_count = order.shape[0]
    buckets = level_offsets.shape[0] - 1
    for q in range(bone_count):
        position[order[q]] = q
    for q in range(bone_count):
        j = order[q]
        lvl = int(0)
        for n in range(neighbour_counts[j]):
            k = neighbours[j, n]
            if position[k] < q:
                lvl = wp.max(lvl, level[k] + 1)
        for e in range(joint_offsets[j], joint_offsets[j + 1]):
            k = joint_other[e]
            if position[k] < q:
                lvl = wp.max(lvl, level[k] + 1)
        k = pivot_bone[j]
        if k >= 0:
            if position[k] < q:
                lvl = wp.max(lvl, level[k] + 1)
        level[j] = lvl
    # Bucket the bones by level, each bucket in `order` (a counting sort).
    for b in range(buckets + 1):
        level_offsets[b] = 0
    for q in range(bone_count):
        b = wp.min(level[order[q]], buckets - 1)
        level_offsets[b + 1] = level_offsets[b + 1] + 1
    for b in range(buckets):
        level_offsets[b + 1] = level_offsets[b + 1] + level_offsets[b]
    for b in range(buckets):
        position[b] = level_offsets[b]  # reused as each bucket's fill pointer
    for q in range(bone_count):
        j = order[q]
        b = wp.min(level[j], buckets - 1)
        level_bones[position[b]] = j
        position[b] = position[b] + 1


@wp.kernel
def _update_level(
    bucket: int,
    last: int,
    level_offsets: wp.array(dtype=wp.int32),
    level_bones: wp.array(dtype=wp.int32),
    frame_mom: wp.array2d(dtype=wp.mat44d),
    pair_mom: wp.array2d(dtype=wp.mat44d),
    neighbour_counts: wp.array(dtype=wp.int32),
    neighbours: wp.array2d(dtype=wp.int32),
    joint_offsets: wp.array(dtype=wp.int32),
    joint_points: wp.array(dtype=wp.vec3d),
    joint_other: wp.array(dtype=wp.int32),
    joint_weight: wp.array(dtype=wp.float64),
    pivot_bone: wp.array(dtype=wp.int32),
    pivot_point: wp.array(dtype=wp.vec3d),
    proximal: wp.float64,
    min_mass: wp.float64,
    transforms: wp.array2d(dtype=wp.mat44d),
):
    # Thread (t, q): the q-th bone of this level at frame t. The last bucket holds every
    # deeper level: its bones run one after the other, in order, by thread q = 0.
    t, q = wp.tid()
    start = level_offsets[bucket]
    end = level_offsets[bucket + 1]
    if last == 0:
        if start + q < end:
            update_bone(t, level_bones[start + q], frame_mom, pair_mom, neighbour_counts, neighbours, joint_offsets,
                        joint_points, joint_other, joint_weight, pivot_bone, pivot_point, proximal, min_mass,
                        transforms)  # fmt: skip
    elif q == 0:
        for e in range(start, end):
            update_bone(t, level_bones[e], frame_mom, pair_mom, neighbour_counts, neighbours, joint_offsets,
                        joint_points, joint_other, joint_weight, pivot_bone, pivot_point, proximal, min_mass,
                        transforms)  # fmt: skip


#: Levels of the (frame, bone) transform update launched per sweep: bones deeper in the
#: Gauss-Seidel wavefront share the last one, run in order there (exact either way).
LEVEL_BUCKETS = 16


@dataclass
class LevelScratch:
    """Device buffers of the (frame, bone) schedule for ``bone_count`` bones."""

    position: wp.array
    level: wp.array
    offsets: wp.array
    bones: wp.array

    @staticmethod
    def make(bone_count: int, device, buckets: int = LEVEL_BUCKETS) -> "LevelScratch":
        buckets = max(1, min(int(buckets), bone_count))  # no empty launches for a few bones
        return LevelScratch(
            position=wp.empty(max(bone_count, buckets), dtype=wp.int32, device=device),
            level=wp.empty(bone_count, dtype=wp.int32, device=device),
            offsets=wp.empty(buckets + 1, dtype=wp.int32, device=device),
            bones=wp.empty(bone_count, dtype=wp.int32, device=device),
        )


SCHEDULES = ("frames", "lanes", "levels")


def transform_schedule(device, schedule: str | None = None) -> str:
    """How the transform update spreads over threads: ``schedule`` if given, else the
    ``WARPSKIN_TRANSFORM_SCHEDULE`` variable if set, else ``"lanes"`` on CUDA and
    ``"frames"`` on the CPU.

    ``"frames"``: one thread a frame's whole sweep. ``"lanes"``: a warp a frame, a lane
    a neighbour's product (:func:`_update_transforms_lanes`). ``"levels"``: (frame, bone)
    pairs, the bones of one Gauss-Seidel level at once, a launch a level. All three give
    the same transforms bit for bit; on the CPU a frame's thread is the fastest (the
    frames fill the cores), on CUDA a small mesh's frames are too few threads.
    """
    if schedule is None:
        schedule = os.environ.get("WARPSKIN_TRANSFORM_SCHEDULE") or None
    if schedule is None:
        return "lanes" if wp.get_device(device).is_cuda else "frames"
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {', '.join(SCHEDULES)}, got {schedule!r}")
    return schedule


def use_levels(device, schedule: str | None = None) -> bool:
    """Whether :func:`transform_schedule` is ``"levels"`` (the update then needs a :class:`LevelScratch`)."""
    return transform_schedule(device, schedule) == "levels"


def update_transforms(
    frame_mom: wp.array,
    pair_mom: wp.array,
    neighbour_counts: wp.array,
    neighbours: wp.array,
    transforms: wp.array,
    sweeps: int = 1,
    proximal: float = 1e-7,
    min_mass: float = 1e-12,
    joints: JointConstraints | None = None,
    schedule: str | None = None,
    scratch: "LevelScratch | None" = None,
) -> wp.array:
    """Update ``transforms`` [T, B] in place; bones with ``sum w^2 <= min_mass`` keep theirs.

    ``joints`` (optional) adds the skeleton's joint constraints (see :class:`JointConstraints`).
    ``schedule``: see :func:`transform_schedule` (the same result bit for bit whichever runs).
    ``scratch``: the levels schedule's buffers, reused (needed for graph capture: nothing
    is allocated then).
    """
    bone_count = frame_mom.shape[1]
    device = transforms.device
    if joints is None:
        joints = JointConstraints.empty(bone_count, device)
    joint_args = [joints.offsets, joints.points, joints.other, joints.weight, joints.pivot_bone, joints.pivot_point]
    chosen = transform_schedule(device, schedule)
    if chosen == "lanes":
        if bone_count and transforms.shape[0]:
            wp.launch_tiled(
                _update_transforms_lanes, dim=[transforms.shape[0]],
                inputs=[frame_mom, pair_mom, neighbour_counts, neighbours, *joint_args, joints.order, sweeps, proximal,
                        min_mass, transforms],
                block_dim=FRAME_LANES, device=device,
            )  # fmt: skip
        return transforms
    if chosen == "frames":
        launch(
            _update_transforms,
            dim=transforms.shape[0],
            inputs=[frame_mom, pair_mom, neighbour_counts, neighbours, *joint_args, joints.order, sweeps, proximal,
                    min_mass, transforms],  # fmt: skip
            device=device,
            min_chunk=1,  # a thread is a frame's whole Gauss-Seidel pass
        )
        return transforms
    if bone_count == 0 or transforms.shape[0] == 0:
        return transforms
    if scratch is None or scratch.level.shape[0] != bone_count:
        scratch = LevelScratch.make(bone_count, device)
    buckets = scratch.offsets.shape[0] - 1
    wp.launch(
        _bone_levels, dim=1,
        inputs=[neighbour_counts, neighbours, joints.offsets, joints.other, joints.pivot_bone, joints.order,
                scratch.position, scratch.level, scratch.offsets, scratch.bones],
        device=device,
    )  # fmt: skip
    rest = [scratch.offsets, scratch.bones, frame_mom, pair_mom, neighbour_counts, neighbours, *joint_args,
            proximal, min_mass, transforms]  # fmt: skip
    for _ in range(sweeps):
        for bucket in range(buckets):
            wp.launch(_update_level, dim=(transforms.shape[0], bone_count),
                      inputs=[bucket, int(bucket == buckets - 1), *rest], device=device)  # fmt: skip
    return transforms


@wp.kernel
def _lock_bones(locked: wp.array(dtype=wp.int32), pair_mom: wp.array2d(dtype=wp.mat44d)):
    j = wp.tid()
    if locked[j] != 0:
        pair_mom[j, j] = wp.mat44d()


def lock_bones(pair_mom: wp.array, locked: wp.array) -> wp.array:
    """Zero the self moment ``P[j, j]`` of every bone with ``locked[j] != 0``, in place.

    :func:`update_transforms` then leaves those bones' transforms as they are
    (their mass reads as zero) while the others still see them through the
    cross moments ``P[k, j]``: a locked bone is an exact, fixed part of the fit.
    """
    wp.launch(_lock_bones, dim=locked.shape[0], inputs=[locked, pair_mom], device=pair_mom.device)
    return pair_mom


@wp.kernel
def _extrapolate_rigid(
    offset: int,
    fitted: wp.array2d(dtype=wp.mat44d),
    old: wp.array2d(dtype=wp.mat44d),
    beta: wp.float64,
    out: wp.array2d(dtype=wp.mat44d),
):
    # fitted + beta (fitted - old), its rotation block projected back onto SO(3).
    t, j = wp.tid()
    t += offset
    a = fitted[t, j]
    m = a + beta * (a - old[t, j])
    out[t, j] = compose(closest_rotation(linear_part(m)), wp.vec3d(m[0, 3], m[1, 3], m[2, 3]))


#: SVDs a chunk of a split [T, B] launch of one SVD a thread holds at least (the pool's
#: hand-off costs about as much as 1000 of them on the 2-core machine).
SVD_CHUNK = 4096


def extrapolate_rigid(fitted, old, beta: float, out):
    """``out = fitted + beta (fitted - old)`` per frame and bone, rotations kept rigid (the
    alternation's momentum step); all [T, B] mat44d."""
    # An SVD per frame and bone: 40k of them on a long sequence, worth every core; a
    # short one's are not (the horse's 1440: 0.18 ms on one thread against 0.19 ms split,
    # benchmarks/results/cpu_kernels_s20*).
    launch(_extrapolate_rigid, dim=out.shape, inputs=[fitted, old, float(beta), out], device=out.device,
           min_chunk=min_rows(out.shape[1], SVD_CHUNK))
    return out


@wp.kernel
def _extrapolate_rigid_by(
    offset: int,
    fitted: wp.array2d(dtype=wp.mat44d),
    old: wp.array2d(dtype=wp.mat44d),
    beta: wp.array(dtype=wp.float64),
    out: wp.array2d(dtype=wp.mat44d),
):
    # As _extrapolate_rigid, the fraction read from the device (a graph replays it).
    t, j = wp.tid()
    t += offset
    a = fitted[t, j]
    m = a + beta[0] * (a - old[t, j])
    out[t, j] = compose(closest_rotation(linear_part(m)), wp.vec3d(m[0, 3], m[1, 3], m[2, 3]))


def extrapolate_rigid_by(fitted, old, beta: wp.array, out):
    """:func:`extrapolate_rigid` with the fraction in ``beta`` ([1] float64 on the device),
    so that a captured graph takes a new fraction each time it is replayed."""
    launch(_extrapolate_rigid_by, dim=out.shape, inputs=[fitted, old, beta, out], device=out.device,
           min_chunk=min_rows(out.shape[1], SVD_CHUNK))
    return out


@wp.kernel
def _point_rows(transforms: wp.array2d(dtype=wp.mat44d), out: wp.array3d(dtype=wp.vec4d)):
    t, j = wp.tid()
    m = transforms[t, j]
    out[j, t, 0] = m[0]
    out[j, t, 1] = m[1]
    out[j, t, 2] = m[2]


def point_rows(transforms, out=None):
    """The three point rows of every ``[R | T]``, bone-major: [B, T, 3] of vec4d.

    What the CPU's weight solve reads in its pass over a vertex's frames: one bone's
    frames are then contiguous, so that a thread streams them (CUDA's, in bone order,
    reads the [T, B] table: faster there), and the homogeneous row is not stored. The
    same values: the solve's sums are bit for bit those from the table.
    """
    t, b = transforms.shape
    if out is None:
        out = wp.empty((b, t, 3), dtype=wp.vec4d, device=transforms.device)
    # The first out.shape[0] bones (a solve over fewer bones than the table holds).
    b = min(b, out.shape[0])
    if t and b:
        wp.launch(_point_rows, dim=(t, b), inputs=[transforms, out], device=transforms.device)
    return out
