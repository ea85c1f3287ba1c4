"""Bone lanes: the CPU's scans of every bone for every vertex, LANES bones at once.

Scanning every bone for every vertex (the weight step's screening, the clustering's
reassignment; :func:`kernels_subspace.screen_bones`, :func:`kernels_subspace.reassign`) one
bone at a time is a chain of dependent 4-wide adds per bone. On the CPU it runs faster as
LANES bones at once: the bones' subspace factors and Gram diagonals laid out bone-minor
(:func:`lane_tables`), so that each step is one LANES-wide operation the compiler
vectorises. Each lane does the same operations in the same order as
:func:`kernels_subspace.single_bone_errors` does for its bone, so the errors are the same bit
for bit, and so are the rankings. Not on CUDA, where a thread's LANES-wide vectors would not
fit its registers (a module of its own, which CUDA never loads).
"""

import warp as wp

from ..kernels.binaries import OPTIONS
from ..kernels.common import vec8d

wp.set_module_options(OPTIONS)

ivec8 = wp.types.vector(length=8, dtype=wp.int32)

#: Bones a lane table holds per chunk (the horse at 30 bones, screening 5.4-5.9 -> 1.9 ms a call on 2 cores:
#: benchmarks/results/cpu_oneoffs_s26/lanes_ab.txt).
LANES = 32
#: Fewest bones for which the lane kernels pay (below, one chunk costs more than the bones one by one).
LANES_MIN_BONES = 8
vec_lanes = wp.types.vector(length=LANES, dtype=wp.float32)
vec_lanes_d = wp.types.vector(length=LANES, dtype=wp.float64)


@wp.kernel
def _lane_tables(
    bone_basis: wp.array2d(dtype=wp.vec4),
    gram_q: wp.array2d(dtype=wp.mat44d),
    bone_count: int,
    z_lanes: wp.array2d(dtype=vec_lanes),
    q_lanes: wp.array2d(dtype=vec_lanes_d),
):
    # Row 4k + c of chunk h: entry c of Z[b, k] for its LANES bones b; rows 4r.. of the Gram
    # table: entry (e / 4, e % 4) of Q[b, b]. Bones past the last are zero (never read).
    h, e = wp.tid()
    rows = z_lanes.shape[1]
    if e < rows:
        zv = vec_lanes()
        for lane in range(LANES):
            b = h * LANES + lane
            if b < bone_count:
                zv[lane] = bone_basis[b, e // 4][e % 4]
        z_lanes[h, e] = zv
    else:
        f = e - rows
        qv = vec_lanes_d()
        for lane in range(LANES):
            b = h * LANES + lane
            if b < bone_count:
                qv[lane] = gram_q[b, b][f // 4, f % 4]
        q_lanes[h, f] = qv


@wp.func
def lane_errors(
    coeffs: wp.array2d(dtype=wp.float32),
    i: int,
    z_lanes: wp.array2d(dtype=vec_lanes),
    q_lanes: wp.array2d(dtype=vec_lanes_d),
    h: int,
    rank: int,
    vh: wp.vec4d,
):
    """(errors, |A_b v|^2) of vertex i on chunk h's bones: :func:`kernels_subspace.single_bone_errors`, a lane a bone."""
    a0 = vec_lanes()
    a1 = vec_lanes()
    a2 = vec_lanes()
    a3 = vec_lanes()
    for k in range(rank):
        c = coeffs[i, k]
        a0 += c * z_lanes[h, 4 * k]
        a1 += c * z_lanes[h, 4 * k + 1]
        a2 += c * z_lanes[h, 4 * k + 2]
        a3 += c * z_lanes[h, 4 * k + 3]
    v32 = wp.vec4(vh)
    # wp.dot's order: 0 + a_0 v_0 + a_1 v_1 + ...; Q v as Warp's mat-vec, column by column.
    lin = vec_lanes()
    lin += a0 * v32[0]
    lin += a1 * v32[1]
    lin += a2 * v32[2]
    lin += a3 * v32[3]
    quad = vec_lanes_d()
    for r in range(4):
        row = q_lanes[h, 4 * r] * vh[0]
        row += q_lanes[h, 4 * r + 1] * vh[1]
        row += q_lanes[h, 4 * r + 2] * vh[2]
        row += q_lanes[h, 4 * r + 3] * vh[3]
        quad += vh[r] * row
    errs = vec_lanes_d()
    for lane in range(LANES):
        errs[lane] = quad[lane] - wp.float64(2.0) * wp.float64(lin[lane])
    return errs, quad


@wp.kernel
def _screen_lanes(
    offset: int,
    coeffs: wp.array2d(dtype=wp.float32),
    rest: wp.array(dtype=wp.vec3d),
    z_lanes: wp.array2d(dtype=vec_lanes),
    q_lanes: wp.array2d(dtype=vec_lanes_d),
    bone_count: int,
    rank: int,
    alive: wp.array(dtype=wp.int32),
    out: wp.array2d(dtype=wp.int32),
):
    # kernels_subspace._screen_bones by lanes: the same list (keep_best in bone order), kept in registers and
    # written once.
    i = wp.tid() + offset
    v = rest[i]
    vh = wp.vec4d(v[0], v[1], v[2], wp.float64(1.0))
    n_out = out.shape[1]
    if n_out == 0:
        return
    best = ivec8()
    for s in range(8):
        best[s] = -1
    errs = vec8d()
    full = int(0)  # the list's last slot is taken; then `worst` is its error
    worst = wp.float64(0.0)
    for h in range(z_lanes.shape[0]):
        e, quad = lane_errors(coeffs, i, z_lanes, q_lanes, h, rank, vh)
        for lane in range(LANES):
            b = h * LANES + lane
            if b < bone_count:
                if alive[b] != 0:
                    eb = e[lane]
                    if full == 0 or eb < worst:
                        pos = n_out
                        for s in range(n_out):
                            if pos == n_out and (best[s] < 0 or eb < errs[s]):
                                pos = s
                        for ss in range(n_out - 1 - pos):
                            s = n_out - 1 - ss
                            best[s] = best[s - 1]
                            errs[s] = errs[s - 1]
                        best[pos] = b
                        errs[pos] = eb
                        full = int(best[n_out - 1] >= 0)
                        worst = errs[n_out - 1]
    for s in range(n_out):
        out[i, s] = best[s]


@wp.kernel
def _reassign_lanes(
    offset: int,
    coeffs: wp.array2d(dtype=wp.float32),
    rest: wp.array(dtype=wp.vec3d),
    z_lanes: wp.array2d(dtype=vec_lanes),
    q_lanes: wp.array2d(dtype=vec_lanes_d),
    bone_count: int,
    rank: int,
    labels: wp.array(dtype=wp.int32),
    traj_sq: wp.array(dtype=wp.float64),
    out: wp.array(dtype=wp.int32),
    errors: wp.array(dtype=wp.float64),
):
    # kernels_subspace._reassign by lanes: the same choice from the same errors.
    i = wp.tid() + offset
    v = rest[i]
    vh = wp.vec4d(v[0], v[1], v[2], wp.float64(1.0))
    own = labels[i]
    own_err = wp.float64(0.0)
    own_scale = wp.float64(0.0)
    best = int(-1)
    best_err = wp.float64(0.0)
    for h in range(z_lanes.shape[0]):
        e, quad = lane_errors(coeffs, i, z_lanes, q_lanes, h, rank, vh)
        for lane in range(LANES):
            b = h * LANES + lane
            if b < bone_count:
                eb = e[lane]
                if b == own:
                    own_err = eb
                    own_scale = quad[lane]
                if best < 0 or eb < best_err:
                    best = b
                    best_err = eb
    if own >= 0 and own < bone_count:
        if best_err >= own_err - wp.float64(1e-6) * (wp.abs(own_err) + own_scale):
            best = own
            best_err = own_err
    out[i] = best
    errors[i] = wp.max(best_err + traj_sq[i], wp.float64(0.0))


def lane_tables(bone_basis_, gram_q, bone_count: int):
    """The bones' factors and Gram diagonals laid out for the lane kernels: ([H, 4r], [H, 16])
    of LANES-vectors, H = ceil(bone_count / LANES) chunks."""
    chunks = max((bone_count + LANES - 1) // LANES, 1)
    rows = 4 * bone_basis_.shape[1]
    device = bone_basis_.device
    z_lanes = wp.empty((chunks, rows), dtype=vec_lanes, device=device)
    q_lanes = wp.empty((chunks, 16), dtype=vec_lanes_d, device=device)
    wp.launch(_lane_tables, dim=(chunks, rows + 16), inputs=[bone_basis_, gram_q, bone_count, z_lanes, q_lanes],
              device=device)  # fmt: skip
    return z_lanes, q_lanes


def by_lanes(device, bone_count: int, choice: bool | None = None) -> bool:
    """Whether the bone scans run by lanes: ``choice`` where given, else on the CPU from
    :data:`LANES_MIN_BONES` bones on."""
    if choice is not None:
        return bool(choice)
    return wp.get_device(device).is_cpu and bone_count >= LANES_MIN_BONES
