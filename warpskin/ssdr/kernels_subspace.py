"""A low-rank trajectory subspace for cheap bone screening.

Stack vertex i's frames into one 3T vector f_i. A few principal directions U
(3T x r, r << 3T) hold almost all of their energy, so ``f_i ~ U c_i`` and the
cross term of a single-bone fit error, ``<f_i, A_j ṽ_i>`` with A_j the bone's
stacked 3x4 transforms, costs O(r) instead of O(T):
``<f_i, A_j ṽ_i> ~ sum_k c_ik <Z_jk, ṽ_i>`` with ``Z_jk = U_k^T A_j`` (a 4-vector).
Used to rank bones for a vertex (clustering, weight candidates); every fit
that is kept is then computed exactly.
"""

import warp as wp

from ..kernels.binaries import OPTIONS
from ..kernels.common import keep_best, vec8d
from ..kernels.launch import launch
from ..kernels.sums import chunk_count, sum_chunks
from . import kernels_lanes as kl

wp.set_module_options(OPTIONS)

@wp.kernel
def _gather(frames: wp.array2d(dtype=wp.vec3), samples: wp.array(dtype=wp.int32), out: wp.array2d(dtype=wp.vec3)):
    t, e = wp.tid()
    out[t, e] = frames[t, samples[e]]


#: Directions a thread of :func:`project` sums.
PROJECT_BLOCK = 4


@wp.kernel
def _project(offset: int, frames: wp.array2d(dtype=wp.vec3), basis: wp.array2d(dtype=wp.vec3), out: wp.array2d(dtype=wp.float32)):
    # Four directions a thread: the vertex's frames are read once for the four (a thread a
    # direction read them r times); each coefficient sums the same terms in the same order.
    i, kb = wp.tid()
    i += offset
    last = basis.shape[1] - 1
    k0 = kb * 4
    k1 = wp.min(k0 + 1, last)
    k2 = wp.min(k0 + 2, last)
    k3 = wp.min(k0 + 3, last)
    a0 = float(0.0)
    a1 = float(0.0)
    a2 = float(0.0)
    a3 = float(0.0)
    for t in range(frames.shape[0]):
        p = frames[t, i]
        a0 += wp.dot(p, basis[t, k0])
        a1 += wp.dot(p, basis[t, k1])
        a2 += wp.dot(p, basis[t, k2])
        a3 += wp.dot(p, basis[t, k3])
    out[i, k0] = a0
    if k0 + 1 <= last:
        out[i, k1] = a1
    if k0 + 2 <= last:
        out[i, k2] = a2
    if k0 + 3 <= last:
        out[i, k3] = a3


@wp.kernel
def _bone_basis(basis: wp.array2d(dtype=wp.vec3), transforms: wp.array2d(dtype=wp.mat44d), out: wp.array2d(dtype=wp.vec4)):
    j, k = wp.tid()
    acc = wp.vec4d()
    for t in range(basis.shape[0]):
        u = wp.vec3d(basis[t, k])
        m = transforms[t, j]
        # u^T [R | T]: one entry per column of the 3x4 transform.
        for c in range(4):
            acc[c] = acc[c] + u[0] * m[0, c] + u[1] * m[1, c] + u[2] * m[2, c]
    out[j, k] = wp.vec4(acc)


@wp.func
def single_bone_errors(
    coeffs: wp.array2d(dtype=wp.float32),
    i: int,
    bone_basis: wp.array2d(dtype=wp.vec4),
    gram_q: wp.array2d(dtype=wp.mat44d),
    b0: int,
    b1: int,
    b2: int,
    b3: int,
    rank: int,
    vh: wp.vec4d,
):
    """Vertex i's approximate error on each of bones b0..b3 alone,
    |A_b v|^2 - 2 <f, A_b v>, from the leading ``rank`` subspace coefficients (the |f|^2
    term is the same for every bone). Four bones a call: their four independent sums in
    one loop let the CPU overlap their latencies (one sum alone waits on each add)."""
    acc0 = wp.vec4()
    acc1 = wp.vec4()
    acc2 = wp.vec4()
    acc3 = wp.vec4()
    for k in range(rank):
        c = coeffs[i, k]
        acc0 += c * bone_basis[b0, k]
        acc1 += c * bone_basis[b1, k]
        acc2 += c * bone_basis[b2, k]
        acc3 += c * bone_basis[b3, k]
    v32 = wp.vec4(vh)
    two = wp.float64(2.0)
    return wp.vec4d(
        wp.dot(vh, gram_q[b0, b0] * vh) - two * wp.float64(wp.dot(acc0, v32)),
        wp.dot(vh, gram_q[b1, b1] * vh) - two * wp.float64(wp.dot(acc1, v32)),
        wp.dot(vh, gram_q[b2, b2] * vh) - two * wp.float64(wp.dot(acc2, v32)),
        wp.dot(vh, gram_q[b3, b3] * vh) - two * wp.float64(wp.dot(acc3, v32)),
    )


@wp.func
def next_four_errors(
    coeffs: wp.array2d(dtype=wp.float32),
    i: int,
    bone_basis: wp.array2d(dtype=wp.vec4),
    gram_q: wp.array2d(dtype=wp.mat44d),
    b: int,
    bone_count: int,
    rank: int,
    vh: wp.vec4d,
):
    """:func:`single_bone_errors` of bones b..b+3 (past the last bone: the last again)."""
    last = bone_count - 1
    return single_bone_errors(coeffs, i, bone_basis, gram_q, b, wp.min(b + 1, last), wp.min(b + 2, last),
                              wp.min(b + 3, last), rank, vh)  # fmt: skip


@wp.kernel
def _screen_bones(
    offset: int,
    coeffs: wp.array2d(dtype=wp.float32),
    rest: wp.array(dtype=wp.vec3d),
    bone_basis: wp.array2d(dtype=wp.vec4),
    gram_q: wp.array2d(dtype=wp.mat44d),
    bone_count: int,
    rank: int,
    alive: wp.array(dtype=wp.int32),
    out: wp.array2d(dtype=wp.int32),
):
    # The out.shape[1] bones with the smallest approximate single-bone error
    # |A_j ṽ|^2 - 2 <f, A_j ṽ> (the |f|^2 term is the same for every bone).
    i = wp.tid() + offset
    v = rest[i]
    vh = wp.vec4d(v[0], v[1], v[2], wp.float64(1.0))
    n_out = out.shape[1]
    for s in range(n_out):
        out[i, s] = -1
    errs = vec8d()
    for b0 in range(0, bone_count, 4):
        e4 = next_four_errors(coeffs, i, bone_basis, gram_q, b0, bone_count, rank, vh)
        for d in range(4):
            b = b0 + d
            if b < bone_count:
                if alive[b] != 0:
                    errs = keep_best(out, i, errs, b, e4[d])



@wp.kernel
def _reassign(
    offset: int,
    coeffs: wp.array2d(dtype=wp.float32),
    rest: wp.array(dtype=wp.vec3d),
    bone_basis: wp.array2d(dtype=wp.vec4),
    gram_q: wp.array2d(dtype=wp.mat44d),
    bone_count: int,
    rank: int,
    labels: wp.array(dtype=wp.int32),
    traj_sq: wp.array(dtype=wp.float64),
    out: wp.array(dtype=wp.int32),
    errors: wp.array(dtype=wp.float64),
):
    # k-means assignment: the best bone, but a vertex only leaves its cluster for
    # a clearly better one, so clusters of identical motion do not drain each other.
    i = wp.tid() + offset
    v = rest[i]
    vh = wp.vec4d(v[0], v[1], v[2], wp.float64(1.0))
    own = labels[i]
    own_err = wp.float64(0.0)
    own_scale = wp.float64(0.0)
    best = int(-1)
    best_err = wp.float64(0.0)
    for b0 in range(0, bone_count, 4):
        e4 = next_four_errors(coeffs, i, bone_basis, gram_q, b0, bone_count, rank, vh)
        for d in range(4):
            b = b0 + d
            if b < bone_count:
                e = e4[d]
                if b == own:
                    own_err = e
                    own_scale = wp.dot(vh, gram_q[b, b] * vh)
                if best < 0 or e < best_err:
                    best = b
                    best_err = e
    if own >= 0 and own < bone_count:
        if best_err >= own_err - wp.float64(1e-6) * (wp.abs(own_err) + own_scale):
            best = own
            best_err = own_err
    out[i] = best
    errors[i] = wp.max(best_err + traj_sq[i], wp.float64(0.0))


@wp.kernel
def _removal_costs(
    offset: int,
    coeffs: wp.array2d(dtype=wp.float32),
    rest: wp.array(dtype=wp.vec3d),
    bone_basis: wp.array2d(dtype=wp.vec4),
    gram_q: wp.array2d(dtype=wp.mat44d),
    bone_count: int,
    rank: int,
    labels: wp.array(dtype=wp.int32),
    cost: wp.array(dtype=wp.float64),
    alternative: wp.array(dtype=wp.int32),
):
    # What the vertex would lose if its bone went: the approximate error of the best
    # other bone minus its own bone's (same screening measure as _reassign).
    i = wp.tid() + offset
    v = rest[i]
    vh = wp.vec4d(v[0], v[1], v[2], wp.float64(1.0))
    own = labels[i]
    own_err = wp.float64(0.0)
    best = int(-1)
    best_err = wp.float64(0.0)
    for b0 in range(0, bone_count, 4):
        e4 = next_four_errors(coeffs, i, bone_basis, gram_q, b0, bone_count, rank, vh)
        for d in range(4):
            b = b0 + d
            if b < bone_count:
                e = e4[d]
                if b == own:
                    own_err = e
                elif best < 0 or e < best_err:
                    best = b
                    best_err = e
    alternative[i] = best
    cost[i] = wp.max(best_err - own_err, wp.float64(0.0))


@wp.kernel
def _subspace_moments(
    offset: int,
    coeffs: wp.array2d(dtype=wp.float32),
    rest: wp.array(dtype=wp.vec3d),
    vertex: wp.array(dtype=wp.int32),
    weight: wp.array(dtype=wp.float64),
    offsets: wp.array(dtype=wp.int32),
    out: wp.array3d(dtype=wp.vec4d),
):
    # C[j, k] = sum_i w_ij c_ik [v_i; 1]: the frame moments' factor in the subspace.
    # Thread (j, k, c) sums chunk c of bone j's slots (fixed chunks: deterministic sums).
    j, k, c = wp.tid()
    j += offset
    chunks = out.shape[0]
    first = offsets[j]
    length = offsets[j + 1] - first
    acc = wp.vec4d()
    for e in range(first + (length * c) // chunks, first + (length * (c + 1)) // chunks):
        i = vertex[e]
        v = rest[i]
        acc += (weight[e] * wp.float64(coeffs[i, k])) * wp.vec4d(v[0], v[1], v[2], wp.float64(1.0))
    out[c, j, k] = acc


#: Fewest chunks per bone of the subspace moments on CUDA: while the clustering has few
#: bones, one thread per (bone, direction) would each walk a large part of the mesh alone.
FACTOR_CHUNKS = 32
#: Threads to aim for when bones are few (more chunks each, at most FACTOR_MAX_CHUNKS).
FACTOR_THREADS = 16384
FACTOR_MAX_CHUNKS = 1024


def factor_chunks(bone_count: int, rank: int, slot_count: int | None = None) -> int:
    """Chunks per (bone, direction) of the CUDA subspace moments (scratch: chunks x B x r vec4d);
    ``slot_count`` is N x K, as for :func:`moments.pair_chunks`."""
    b = max(bone_count, 1)
    slots = None if slot_count is None else slot_count // b
    return chunk_count(b * rank, slots, FACTOR_CHUNKS, FACTOR_THREADS, FACTOR_MAX_CHUNKS)


@wp.kernel
def _expand_moments(
    offset: int,
    basis: wp.array2d(dtype=wp.vec3),
    factors: wp.array2d(dtype=wp.vec4d),
    out: wp.array2d(dtype=wp.mat44d),
):
    # Y[t, j] ~ sum_k U[t, k] C[j, k]^T (rows 0-2; row 3 stays zero).
    t, j = wp.tid()
    t += offset
    y = wp.mat44d()
    for k in range(basis.shape[1]):
        u = wp.vec3d(basis[t, k])
        c = factors[j, k]
        y += wp.outer(wp.vec4d(u[0], u[1], u[2], wp.float64(0.0)), c)
    out[t, j] = y


@wp.kernel
def _seed_distance(
    offset: int,
    coeffs: wp.array2d(dtype=wp.float32),
    rest: wp.array(dtype=wp.vec3d),
    labels: wp.array(dtype=wp.int32),
    seed_of_label: wp.array(dtype=wp.int32),
    out: wp.array(dtype=wp.float64),
):
    # Squared trajectory-space distance (rest pose and frames) to the seed of the
    # vertex's cluster, measured in the subspace; -1 where the cluster has no seed.
    i = wp.tid() + offset
    s = seed_of_label[labels[i]]
    if s < 0:
        out[i] = wp.float64(-1.0)
        return
    d = rest[i] - rest[s]
    acc = wp.dot(d, d)
    for k in range(coeffs.shape[1]):
        dc = wp.float64(coeffs[i, k] - coeffs[s, k])
        acc += dc * dc
    out[i] = acc


def gather(frames, samples, out=None):
    """The frames of the sample vertices, [T, len(samples)] vec3."""
    if out is None:
        out = wp.empty((frames.shape[0], samples.shape[0]), dtype=wp.vec3, device=frames.device)
    if samples.shape[0]:
        wp.launch(_gather, dim=out.shape, inputs=[frames, samples, out], device=frames.device)
    return out


def project(frames, basis, out=None):
    """Coefficients ``c_i = U^T f_i``, [N, r] float32, for a basis [T, r] of vec3."""
    n = frames.shape[1]
    r = basis.shape[1]
    if out is None:
        out = wp.empty((n, r), dtype=wp.float32, device=frames.device)
    if n and r:
        launch(_project, dim=(n, (r + PROJECT_BLOCK - 1) // PROJECT_BLOCK), inputs=[frames, basis, out],
               device=frames.device)  # fmt: skip
    return out


def bone_basis(basis, transforms, bone_count: int, out=None):
    """``Z[j, k] = U_k^T [R_j | T_j]`` stacked over frames, [B, r] of vec4 (float32: ranking only)."""
    r = basis.shape[1]
    if out is None:
        out = wp.empty((transforms.shape[1], r), dtype=wp.vec4, device=basis.device)
    wp.launch(_bone_basis, dim=(bone_count, r), inputs=[basis, transforms, out], device=basis.device)
    return out


def reassign(
    coeffs, rest, bone_basis_, gram_q, bone_count: int, labels, traj_sq, out, errors, rank: int | None = None,
    lanes: bool | None = None,
):
    """k-means step: each vertex to the bone that fits it best (approximately), ties kept home.

    Writes the new labels to ``out`` and the approximate squared fit error to ``errors``.
    ``lanes``: as in :func:`screen_bones`.
    """
    rank = coeffs.shape[1] if rank is None else min(int(rank), coeffs.shape[1])
    if kl.by_lanes(rest.device, bone_count, lanes):
        z_lanes, q_lanes = kl.lane_tables(bone_basis_, gram_q, bone_count)
        launch(kl._reassign_lanes, dim=rest.shape[0],
               inputs=[coeffs, rest, z_lanes, q_lanes, bone_count, rank, labels, traj_sq, out, errors],
               device=rest.device)  # fmt: skip
        return
    launch(
        _reassign,
        dim=rest.shape[0],
        inputs=[coeffs, rest, bone_basis_, gram_q, bone_count, rank, labels, traj_sq, out, errors],
        device=rest.device,
    )


def removal_costs(coeffs, rest, bone_basis_, gram_q, bone_count: int, labels, cost, alternative, rank: int | None = None):
    """Per vertex, the approximate error it gains if its own bone is removed, and the bone it would go to."""
    rank = coeffs.shape[1] if rank is None else min(int(rank), coeffs.shape[1])
    launch(
        _removal_costs,
        dim=rest.shape[0],
        inputs=[coeffs, rest, bone_basis_, gram_q, bone_count, rank, labels, cost, alternative],
        device=rest.device,
    )


def subspace_frame_moments(
    basis, coeffs, rest, segments, bone_count: int, factors=None, out=None, chunks: int | None = None
):
    """Frame moments ``Y[t, j]`` [T, B] of the subspace-projected frames (approximate, O(N r)).

    ``chunks``: threads per (bone, direction), each summing a fixed part of the
    bone's slots (default 1 on the CPU, :func:`factor_chunks` on CUDA).
    """
    r = basis.shape[1]
    t = basis.shape[0]
    device = rest.device
    if factors is None or factors.shape[0] < bone_count:
        factors = wp.empty((bone_count, r), dtype=wp.vec4d, device=device)
    if out is None:
        out = wp.empty((t, bone_count), dtype=wp.mat44d, device=device)
    if chunks is None:
        chunks = factor_chunks(bone_count, r, segments.vertex.shape[0]) if device.is_cuda else 1
    partial = wp.empty((chunks, bone_count, r), dtype=wp.vec4d, device=device)
    launch(
        _subspace_moments,
        dim=(bone_count, r, chunks),
        inputs=[coeffs, rest, segments.vertex, segments.weight, segments.offsets, partial],
        device=device,
    )
    sum_chunks(partial, factors[:bone_count])
    launch(_expand_moments, dim=(t, bone_count), inputs=[basis, factors, out], device=device)
    return out


def seed_distance(coeffs, rest, labels, seed_of_label, out):
    """Per vertex, squared trajectory distance to its cluster's seed (subspace measure)."""
    launch(_seed_distance, dim=rest.shape[0], inputs=[coeffs, rest, labels, seed_of_label, out], device=rest.device)


def screen_bones(coeffs, rest, bone_basis_, gram_q, bone_count: int, out, rank: int | None = None, alive=None,
                 lanes: bool | None = None):  # fmt: skip
    """Per vertex, the ``out.shape[1]`` (<= 8) bones that alone fit it best, approximately.

    ``rank`` uses only the leading directions of the subspace (default: all);
    bones with ``alive[b] == 0`` are skipped. ``lanes``: scan the bones by lanes (see
    :func:`kernels_lanes.by_lanes`; the same lists either way).
    """
    if alive is None:
        alive = wp.ones(max(bone_count, 1), dtype=wp.int32, device=rest.device)
    if out.shape[1] > 8:
        raise ValueError(f"at most 8 bones per vertex, asked for {out.shape[1]}")
    rank = coeffs.shape[1] if rank is None else min(int(rank), coeffs.shape[1])
    if kl.by_lanes(rest.device, bone_count, lanes):
        z_lanes, q_lanes = kl.lane_tables(bone_basis_, gram_q, bone_count)
        launch(kl._screen_lanes, dim=rest.shape[0],
               inputs=[coeffs, rest, z_lanes, q_lanes, bone_count, rank, alive, out], device=rest.device)  # fmt: skip
        return
    launch(
        _screen_bones,
        dim=rest.shape[0],
        inputs=[coeffs, rest, bone_basis_, gram_q, bone_count, rank, alive, out],
        device=rest.device,
    )
