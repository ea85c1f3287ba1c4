"""Per-bone moments: the sums that make the transform update independent of N.

With weights fixed, every quantity the rigid transform update needs is a
product of bone transforms with two moment tables (DESIGN.md, Part I):

* frame moments ``Y[t, j] = sum_i w_ij v'_ti [v_i; 1]^T`` (3x4, one per frame and bone),
* pair moments ``P[j, k] = sum_i w_ij w_ik [v_i; 1][v_i; 1]^T`` (4x4, one per bone pair).

and the weight update needs ``Q[j, k] = sum_t M_tj^T M_tk``. All are float64.
"""

from __future__ import annotations


import warp as wp

from ..kernels.binaries import OPTIONS, fused
from ..kernels.launch import launch, min_rows
from ..kernels.sums import chunk_count, scratch_array, sum_chunks

# Fused multiply-adds on the CPU: the frame moments took 22% less on samba (10.0 -> 8.0 ms on
# 2 cores), the same E_RMS to 4 digits on the shared sequences at seeds 0-3.
wp.set_module_options(fused(OPTIONS))


FRAME_BLOCK = 4


@wp.func
def _store_moment(out: wp.array3d(dtype=wp.mat44d), c: int, t: int, j: int, r0: wp.vec4d, r1: wp.vec4d, r2: wp.vec4d):
    if t < out.shape[1]:
        out[c, t, j] = wp.mat44d(
            r0[0], r0[1], r0[2], r0[3],
            r1[0], r1[1], r1[2], r1[3],
            r2[0], r2[1], r2[2], r2[3],
            wp.float64(0.0), wp.float64(0.0), wp.float64(0.0), wp.float64(0.0),
        )


# At most 128 registers a thread on CUDA (two blocks of 256 an SM, 152 registers before): twice
# the warps to hide the frames' latency, 15% faster on the H100 (benchmarks/gpu/bounds.sh).
@wp.kernel(launch_bounds=(256, 2))
def _frame_moments(
    offset: int,
    frames: wp.array2d(dtype=wp.vec3),
    rest: wp.array(dtype=wp.vec3d),
    vertex: wp.array(dtype=wp.int32),
    weight: wp.array(dtype=wp.float64),
    offsets: wp.array(dtype=wp.int32),
    out: wp.array3d(dtype=wp.mat44d),
):
    # Four frames per thread: each slot's vertex, weight and rest point are read
    # once for all four. Row k of Y[t, j] is sum_i v'_tik x_i with x_i = w_ij [v_i; 1]:
    # twelve 4-wide accumulators, which on the CPU are twelve vector registers (x86's
    # AVX2 has sixteen), a third faster than 3x3 and 3x1 sums of scalars.
    # Thread (tb, j, c) takes every chunks-th slot of bone j from c on: neighbouring
    # threads (c) read neighbouring slots, and so neighbouring vertices of one frame
    # (coalesced on CUDA); partial table c is summed afterwards, in a fixed order.
    tb, j, c = wp.tid()
    chunks = out.shape[0]
    t0 = (tb + offset) * 4
    last = frames.shape[0] - 1
    t1 = wp.min(t0 + 1, last)
    t2 = wp.min(t0 + 2, last)
    t3 = wp.min(t0 + 3, last)
    a0, a1, a2 = wp.vec4d(), wp.vec4d(), wp.vec4d()
    b0, b1, b2 = wp.vec4d(), wp.vec4d(), wp.vec4d()
    c0, c1, c2 = wp.vec4d(), wp.vec4d(), wp.vec4d()
    d0, d1, d2 = wp.vec4d(), wp.vec4d(), wp.vec4d()
    for e in range(offsets[j] + c, offsets[j + 1], chunks):
        i = vertex[e]
        w = weight[e]
        r = rest[i]
        x = wp.vec4d(w * r[0], w * r[1], w * r[2], w)
        p = frames[t0, i]
        a0 += wp.float64(p[0]) * x
        a1 += wp.float64(p[1]) * x
        a2 += wp.float64(p[2]) * x
        p = frames[t1, i]
        b0 += wp.float64(p[0]) * x
        b1 += wp.float64(p[1]) * x
        b2 += wp.float64(p[2]) * x
        p = frames[t2, i]
        c0 += wp.float64(p[0]) * x
        c1 += wp.float64(p[1]) * x
        c2 += wp.float64(p[2]) * x
        p = frames[t3, i]
        d0 += wp.float64(p[0]) * x
        d1 += wp.float64(p[1]) * x
        d2 += wp.float64(p[2]) * x
    _store_moment(out, c, t0, j, a0, a1, a2)
    _store_moment(out, c, t0 + 1, j, b0, b1, b2)
    _store_moment(out, c, t0 + 2, j, c0, c1, c2)
    _store_moment(out, c, t0 + 3, j, d0, d1, d2)


# Small launches of long threads (the horse at 30 bones: 30 bones x 273 chunks of pair moments,
# 465 Gram entries of 48 products each) are latency-bound: in blocks of 256 they ran on a few SMs,
# in blocks of 32 on a hundred or so. Horse rounds on an H200: the pair moments 0.42 -> 0.22 ms, the
# Gram 0.17 -> 0.05 ms; the 1M case's 8.4 -> 5.0 and 2.3 -> 0.8 ms (benchmarks/results/gpu_h200_s22;
# 64 was slower). Their own modules, so that the block size goes with each kernel.
SMALL_BLOCKS = {**fused(OPTIONS), "block_dim": 32}


@wp.kernel(module="unique", module_options=SMALL_BLOCKS)
def _pair_moments(
    offset: int,
    rest: wp.array(dtype=wp.vec3d),
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float64),
    order: wp.array(dtype=wp.int32),
    offsets: wp.array(dtype=wp.int32),
    out: wp.array3d(dtype=wp.mat44d),
):
    # Thread (j, c) sums chunk c of bone j's slots into row j of partial table c:
    # no two threads write the same entry, and the chunks are fixed, so the sums are too.
    j, c = wp.tid()
    j += offset
    chunks = out.shape[0]
    k_count = weights.shape[1]
    for k in range(out.shape[2]):
        out[c, j, k] = wp.mat44d()
    first = offsets[j]
    length = offsets[j + 1] - first
    # Every slot has a diagonal term (its own bone): summed in registers, in the
    # same order as before, so only the off-diagonal terms go through memory.
    diag = wp.mat44d()
    for e in range(first + (length * c) // chunks, first + (length * (c + 1)) // chunks):
        slot = order[e]
        i = slot // k_count
        w = weights[i, slot - i * k_count]
        v = rest[i]
        vh = wp.vec4d(v[0], v[1], v[2], wp.float64(1.0))
        o = wp.outer(vh, vh)
        for s in range(k_count):
            w2 = weights[i, s]
            if w2 > wp.float64(0.0):
                k = indices[i, s]
                if k == j:
                    diag = diag + (w * w2) * o
                else:
                    out[c, j, k] = out[c, j, k] + (w * w2) * o
    out[c, j, j] = diag


#: Threads per (4 frames, bone) of the frame moments on CUDA (one warp).
FRAME_CHUNKS = 32
#: More of them where bones are few (the clustering's first levels: the horse's one bone over 48
#: frames was 384 threads of 263 slots each), up to FRAME_MAX_CHUNKS, while the launch stays
#: within FRAME_THREADS threads: the horse's clustering's frame moments 1.10 -> 0.65 ms of
#: kernel, its warm clustering 47 -> 45 ms on an H100 (benchmarks/results/gpu_h100_s30).
FRAME_THREADS = 4096
FRAME_MAX_CHUNKS = 256
#: Most bytes of their partial tables (chunks x T x B mat44d).
FRAME_SCRATCH_BYTES = 1 << 30
#: Scratch of the chunked pair moments on CUDA (chunks x B x B mat44d), at most this many bytes.
PAIR_SCRATCH_BYTES = 1 << 27
#: Fewest chunks per bone on CUDA: one thread per bone would leave the GPU idle (B threads).
PAIR_CHUNKS = 64
#: Threads of the chunked pair moments on CUDA when bones are few (the clustering's first
#: levels have 1, 2, 4 ... bones over every vertex), capped at PAIR_MAX_CHUNKS a bone so
#: that the summing pass stays short.
PAIR_THREADS = 8192
PAIR_MAX_CHUNKS = 1024


@wp.kernel
def _pair_neighbours(
    pair: wp.array2d(dtype=wp.mat44d),
    counts: wp.array(dtype=wp.int32),
    neighbours: wp.array2d(dtype=wp.int32),
):
    # Bones that share at least one vertex with bone j (j itself excluded).
    j = wp.tid()
    n = int(0)
    for k in range(pair.shape[1]):
        if k != j and pair[j, k][3, 3] > wp.float64(0.0):
            neighbours[j, n] = k
            n += 1
    counts[j] = n


@wp.func
def _triangle_start(j: int, b: int) -> int:
    # Index of (j, j) when the upper triangle of a b x b table is stored row by row.
    return j * (2 * b - j + 1) // 2


@wp.kernel(module="unique", module_options=SMALL_BLOCKS)
def _transform_gram(
    offset: int,
    transforms: wp.array2d(dtype=wp.mat44d),
    bone_count: int,
    diagonal: int,
    out: wp.array2d(dtype=wp.mat44d),
):
    # Thread p: entry p of the upper triangle (j <= k) in row order, or (p, p) with
    # `diagonal`. Q[k, j] = Q[j, k]^T holds bit for bit (the same products, summed
    # in the same order), so the lower triangle is written as the transpose.
    p = wp.tid() + offset
    j = p
    k = p
    if diagonal == 0:
        b = bone_count
        disc = wp.float64((2 * b + 1) * (2 * b + 1) - 8 * p)
        j = int(wp.floor((wp.float64(2 * b + 1) - wp.sqrt(disc)) / wp.float64(2.0)))
        j = wp.clamp(j, 0, b - 1)
        # The float guess can be one off either way.
        while j > 0 and _triangle_start(j, b) > p:
            j -= 1
        while j < b - 1 and _triangle_start(j + 1, b) <= p:
            j += 1
        k = j + p - _triangle_start(j, b)
    # Two frames' loads ahead of their products (the loop waited on each frame's before);
    # the same products summed in the same order.
    acc = wp.mat44d()
    frames = transforms.shape[0]
    t = int(0)
    while t + 2 <= frames:
        a0 = transforms[t, j]
        b0 = transforms[t, k]
        a1 = transforms[t + 1, j]
        b1 = transforms[t + 1, k]
        acc += wp.transpose(a0) * b0
        acc += wp.transpose(a1) * b1
        t += 2
    if t < frames:
        acc += wp.transpose(transforms[t, j]) * transforms[t, k]
    # Only the three point rows count: drop the homogeneous row's 1 * 1 per frame.
    acc[3, 3] = acc[3, 3] - wp.float64(transforms.shape[0])
    out[j, k] = acc
    if k != j:
        out[k, j] = wp.transpose(acc)


def frame_moments(frames, rest, weights, segments, bone_count: int, out=None, chunks: int | None = None,
                  scratch: dict | None = None):  # fmt: skip
    """``Y[t, j]`` for every frame and bone, shape [T, B] of mat44d (row 3 zero).

    On the CPU one thread per (4 frames, bone), split over the cores. On CUDA
    ``FRAME_CHUNKS`` threads per (4 frames, bone) interleave over the bone's
    slots, so that a warp reads consecutive vertices of a frame, then a second
    pass sums the partial tables. ``chunks`` forces a count (tests); ``scratch``
    (a dict) keeps the partial tables between calls (see :func:`scratch_array`).
    """
    t_count = frames.shape[0]
    device = frames.device
    if out is None:
        out = wp.empty((t_count, bone_count), dtype=wp.mat44d, device=device)
    if bone_count == 0 or t_count == 0:
        return out
    blocks = (t_count + FRAME_BLOCK - 1) // FRAME_BLOCK
    inputs = [frames, rest, segments.vertex, segments.weight, segments.offsets]
    if chunks is None:
        chunks = 1 if not device.is_cuda else max(1, min(frame_chunks(blocks, bone_count), FRAME_SCRATCH_BYTES // (t_count * bone_count * 128)))
    if chunks == 1:
        launch(_frame_moments, dim=(blocks, bone_count, 1), inputs=[*inputs, out.reshape((1, t_count, bone_count))],
               device=device)
        return out
    partial = scratch_array(scratch, "frame_moments", (chunks, t_count, bone_count), wp.mat44d, device)
    launch(_frame_moments, dim=(blocks, bone_count, chunks), inputs=[*inputs, partial], device=device)
    sum_chunks(partial, out)
    return out


def frame_chunks(blocks: int, bone_count: int) -> int:
    """Chunks a (4 frames, bone) of the CUDA frame moments: FRAME_CHUNKS, more (up to
    FRAME_MAX_CHUNKS) while blocks x bones x chunks stays within FRAME_THREADS."""
    return max(FRAME_CHUNKS, min(FRAME_MAX_CHUNKS, FRAME_THREADS // max(blocks * bone_count, 1)))


@wp.kernel
def _add_moves(
    offset: int,
    rest: wp.array(dtype=wp.vec3d),
    vertex: wp.array(dtype=wp.int32),
    weight: wp.array(dtype=wp.float64),
    offsets: wp.array(dtype=wp.int32),
    moved: wp.array3d(dtype=wp.mat44d),
    frame_mom: wp.array2d(dtype=wp.mat44d),
    pair_mom: wp.array2d(dtype=wp.mat44d),
):
    t, j = wp.tid()
    t += offset
    frame_mom[t, j] = frame_mom[t, j] + moved[0, t, j]
    if t == 0:
        # One bone a vertex: only the diagonal of the pair moments has terms.
        diag = pair_mom[j, j]
        for e in range(offsets[j], offsets[j + 1]):
            v = rest[vertex[e]]
            vh = wp.vec4d(v[0], v[1], v[2], wp.float64(1.0))
            diag = diag + weight[e] * wp.outer(vh, vh)
        pair_mom[j, j] = diag


def add_moves(frames, rest, vertex, weight, offsets, bone_count: int, frame_mom, pair_mom, scratch: dict | None = None):
    """Update the moment tables of one-bone-a-vertex weights (weight 1) for vertices that changed bones.

    ``vertex``/``weight``/``offsets``: signed slots grouped by bone (a CSR over ``bone_count``
    bones): a vertex that left bone a for bone b is a slot of weight -1 in a's group and one of
    +1 in b's. ``frame_mom`` [T, B] gains their frame moments and ``pair_mom``'s diagonal their
    pair moments; off the diagonal it stays zero (no two bones share a vertex). The same sums
    in another order than a fresh :func:`frame_moments`: equal to round-off; the masses
    (``P[j, j][3, 3]``, counts of vertices) exactly.
    """
    device = frames.device
    t_count = frames.shape[0]
    if bone_count == 0 or t_count == 0:
        return
    moved = scratch_array(scratch, "moved_moments", (1, t_count, bone_count), wp.mat44d, device)
    blocks = (t_count + FRAME_BLOCK - 1) // FRAME_BLOCK
    # A few hundred slots: one thread unless a block of frames holds real work.
    launch(_frame_moments, dim=(blocks, bone_count, 1), inputs=[frames, rest, vertex, weight, offsets, moved],
           device=device, min_chunk=min_rows(FRAME_BLOCK * vertex.shape[0], 1 << 16))  # fmt: skip
    launch(_add_moves, dim=(t_count, bone_count), inputs=[rest, vertex, weight, offsets, moved, frame_mom, pair_mom],
           device=device, min_chunk=t_count)  # fmt: skip


def pair_chunks(bone_count: int, slot_count: int | None = None) -> int:
    """Chunks per bone of the CUDA pair moments (their scratch: chunks x B x B mat44d);
    ``slot_count`` is N x K."""
    b = max(bone_count, 1)
    wanted = chunk_count(b, None if slot_count is None else slot_count // b, PAIR_CHUNKS, PAIR_THREADS, PAIR_MAX_CHUNKS)
    return max(1, min(wanted, PAIR_SCRATCH_BYTES // (b * b * 128)))


def pair_moments(rest, indices, weights, segments, bone_count: int, out=None, chunks: int | None = None,
                 scratch: dict | None = None):  # fmt: skip
    """``P[j, k]`` for every bone pair, shape [B, B] of mat44d.

    On the CPU one thread per bone (split over the cores). On CUDA each bone's
    slots are cut into chunks, one thread each, summed in a second pass: with
    one thread per bone, 100 bones of a 1M-vertex mesh took 0.56 s a call.
    ``chunks`` forces the chunked form (any device; tests use it on the CPU);
    ``scratch`` as in :func:`frame_moments`.
    """
    device = rest.device
    if out is None:
        out = wp.empty((bone_count, bone_count), dtype=wp.mat44d, device=device)
    if bone_count == 0:
        return out
    inputs = [rest, indices, weights, segments.order, segments.offsets]
    if chunks is None and not device.is_cuda:
        launch(_pair_moments, dim=(bone_count, 1), inputs=[*inputs, out.reshape((1, bone_count, bone_count))],
               device=device)
        return out
    if chunks is None:
        chunks = pair_chunks(bone_count, indices.shape[0] * indices.shape[1])
    partial = scratch_array(scratch, "pair_moments", (chunks, bone_count, bone_count), wp.mat44d, device)
    wp.launch(_pair_moments, dim=(bone_count, chunks), inputs=[0, *inputs, partial], device=device,
              block_dim=_pair_moments.module.options["block_dim"])
    sum_chunks(partial, out)
    return out


def pair_neighbours(pair, counts=None, neighbours=None):
    """Per bone, the other bones it shares vertices with: (counts [B], neighbours [B, B])."""
    b = pair.shape[0]
    if counts is None:
        counts = wp.empty(b, dtype=wp.int32, device=pair.device)
    if neighbours is None:
        neighbours = wp.empty((b, b), dtype=wp.int32, device=pair.device)
    wp.launch(_pair_neighbours, dim=b, inputs=[pair, counts, neighbours], device=pair.device)
    return counts, neighbours


#: Matrix products a chunk of a split transform Gram holds at least (see transform_gram).
GRAM_CHUNK = 32768


def transform_gram(transforms, bone_count: int | None = None, out=None, diagonal: bool = False):
    """``Q[j, k] = sum_t M_tj^T M_tk`` for the first ``bone_count`` bones, [B, B] of mat44d.

    ``diagonal`` fills only ``Q[j, j]`` (all the clustering's one-bone fits read),
    B entries instead of B x B; the rest of ``out`` is left as it was.
    """
    b = transforms.shape[1] if bone_count is None else bone_count
    if out is None:
        out = wp.empty((transforms.shape[1], transforms.shape[1]), dtype=wp.mat44d, device=transforms.device)
    entries = b if diagonal else b * (b + 1) // 2
    # Each entry sums T matrix products: split over the cores only in chunks of at least
    # GRAM_CHUNK products (the pool's hand-off costs about as much as 30k of them on the 2-core
    # machine: the horse's 465 x 48 took 0.12 ms split against 0.06 ms on one thread,
    # benchmarks/results/cpu_kernels_s20*).
    launch(_transform_gram, dim=entries, inputs=[transforms, b, int(diagonal), out], device=transforms.device,
           min_chunk=max(8, min_rows(transforms.shape[0], GRAM_CHUNK)))
    return out
