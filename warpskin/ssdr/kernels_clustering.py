"""Kernels of the clustering initialisation: one bone per vertex.

Clusters are fitted with the same moment + transform kernels as SSDR (one-hot
weights make the Gauss-Seidel update plain Kabsch); these kernels measure how
well a bone predicts a vertex's trajectory, split clusters and move vertices
to the neighbouring cluster that predicts them best.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ..kernels.binaries import OPTIONS
from ..kernels.common import keep_best, vec8d
from ..kernels.launch import launch
from ..kernels.sums import sum_chunks

wp.set_module_options(OPTIONS)



@wp.func
def trajectory_error(frames: wp.array2d(dtype=wp.vec3), transforms: wp.array2d(dtype=wp.mat44d), i: int, b: int, v: wp.vec3d) -> wp.float64:
    e = wp.float64(0.0)
    for t in range(frames.shape[0]):
        d = wp.vec3d(frames[t, i]) - wp.transform_point(transforms[t, b], v)
        e += wp.dot(d, d)
    return e


@wp.kernel
def _best_bones(
    offset: int,
    frames: wp.array2d(dtype=wp.vec3),
    rest: wp.array(dtype=wp.vec3d),
    transforms: wp.array2d(dtype=wp.mat44d),
    bone_count: int,
    out: wp.array2d(dtype=wp.int32),
):
    # The out.shape[1] bones that alone predict vertex i best (all bones scanned).
    i = wp.tid() + offset
    v = rest[i]
    n_out = out.shape[1]
    for s in range(n_out):
        out[i, s] = -1
    errs = vec8d()
    for b in range(bone_count):
        e = trajectory_error(frames, transforms, i, b, v)
        errs = keep_best(out, i, errs, b, e)


@wp.kernel
def _jittered(values: wp.array(dtype=wp.float64), seed: int, out: wp.array(dtype=wp.float64)):
    # A seed-dependent tie-breaker: scale by a factor in [0.5, 1.5).
    i = wp.tid()
    state = wp.rand_init(seed, i)
    out[i] = values[i] * wp.float64(0.5 + wp.randf(state))


@wp.kernel
def _segment_argmax(
    values: wp.array(dtype=wp.float64),
    order: wp.array(dtype=wp.int32),
    offsets: wp.array(dtype=wp.int32),
    active: wp.array(dtype=wp.int32),
    out_index: wp.array2d(dtype=wp.int32),
    out_value: wp.array2d(dtype=wp.float64),
):
    # Vertex with the largest value in chunk c of each active cluster (first one on ties).
    j, c = wp.tid()
    chunks = out_index.shape[1]
    best = int(-1)
    best_val = wp.float64(0.0)
    if active[j] != 0:
        first = offsets[j]
        length = offsets[j + 1] - first
        for e in range(first + (length * c) // chunks, first + (length * (c + 1)) // chunks):
            i = order[e]
            if best < 0 or values[i] > best_val:
                best = i
                best_val = values[i]
    out_index[j, c] = best
    out_value[j, c] = best_val


@wp.kernel
def _argmax_chunks(
    index: wp.array2d(dtype=wp.int32), value: wp.array2d(dtype=wp.float64), out: wp.array(dtype=wp.int32)
):
    # Chunks in order, strictly greater wins: the same vertex as one pass over the cluster.
    # Four chunks' loads ahead of their comparisons (one thread walks all 256 chunks).
    j = wp.tid()
    best = int(-1)
    best_val = wp.float64(0.0)
    chunks = index.shape[1]
    c = int(0)
    while c < chunks:
        ids = wp.vec4i(-1, -1, -1, -1)
        vals = wp.vec4d()
        for u in range(4):
            if c + u < chunks:
                ids[u] = index[j, c + u]
                vals[u] = value[j, c + u]
        for u in range(4):
            if ids[u] >= 0:
                if best < 0 or vals[u] > best_val:
                    best = ids[u]
                    best_val = vals[u]
        c += 4
    out[j] = best


@wp.kernel
def _segment_sum(
    values: wp.array(dtype=wp.float64),
    order: wp.array(dtype=wp.int32),
    offsets: wp.array(dtype=wp.int32),
    out: wp.array3d(dtype=wp.float64),
):
    # Chunk c of cluster j, in order; the chunks are summed in a fixed order after.
    c, j = wp.tid()
    chunks = out.shape[0]
    first = offsets[j]
    length = offsets[j + 1] - first
    acc = wp.float64(0.0)
    for e in range(first + (length * c) // chunks, first + (length * (c + 1)) // chunks):
        acc += values[order[e]]
    out[c, j, 0] = acc


@wp.kernel
def _split(
    dist_a: wp.array(dtype=wp.float64),
    dist_b: wp.array(dtype=wp.float64),
    new_label_of: wp.array(dtype=wp.int32),
    labels: wp.array(dtype=wp.int32),
):
    # Vertices of a split cluster nearer seed b than seed a go to the new cluster.
    i = wp.tid()
    n = new_label_of[labels[i]]
    if n >= 0 and dist_b[i] < dist_a[i]:
        labels[i] = n


@wp.kernel
def _plan_splits(
    chosen: wp.array(dtype=wp.int32),
    seed_a: wp.array(dtype=wp.int32),
    seed_b: wp.array(dtype=wp.int32),
    dist_a: wp.array(dtype=wp.float64),
    bone_count: int,
    new_label_of: wp.array(dtype=wp.int32),
    outcome: wp.array(dtype=wp.int32),
):
    # One thread, the chosen clusters in their order: each with two distinct seeds apart
    # takes the next new label. outcome[0]: how many; outcome[1 + m]: 1 where chosen[m] cannot split.
    made = int(0)
    for m in range(chosen.shape[0]):
        c = chosen[m]
        b = seed_b[c]
        if seed_a[c] == b or b < 0 or dist_a[wp.max(b, 0)] <= wp.float64(0.0):
            outcome[1 + m] = 1
        else:
            new_label_of[c] = bone_count + made
            outcome[1 + m] = 0
            made += 1
    outcome[0] = made


@wp.kernel
def _copy_split_motions(new_label_of: wp.array(dtype=wp.int32), transforms: wp.array2d(dtype=wp.mat44d)):
    # A new cluster starts from its parent's motion (new labels are past every parent's).
    t, c = wp.tid()
    n = new_label_of[c]
    if n >= 0:
        transforms[t, n] = transforms[t, c]


@wp.kernel
def _label_seeds(new_label_of: wp.array(dtype=wp.int32), seed_b: wp.array(dtype=wp.int32),
                 labels: wp.array(dtype=wp.int32)):  # fmt: skip
    # The far seed itself always starts its new cluster (ties in the split keep it home).
    c = wp.tid()
    n = new_label_of[c]
    if n >= 0:
        labels[seed_b[c]] = n


def split_by_seeds(chosen, seed_a, seed_b, dist_a, dist_b, bone_count: int, transforms, labels):
    """Split each ``chosen`` cluster (int32 [m] on the device, in order) between its seeds:
    new labels ``bone_count, bone_count + 1, ...`` for those whose seeds are distinct and apart,
    their motions copied from the parent, the vertices nearer seed b moved. All on the device;
    returns the outcome table (int32 [1 + m]: how many split, then 1 for each that cannot)."""
    d = labels.device
    new_label_of = wp.full(bone_count, -1, dtype=wp.int32, device=d)
    outcome = wp.zeros(1 + chosen.shape[0], dtype=wp.int32, device=d)
    wp.launch(_plan_splits, dim=1, inputs=[chosen, seed_a, seed_b, dist_a, bone_count, new_label_of, outcome],
              device=d)  # fmt: skip
    wp.launch(_copy_split_motions, dim=(transforms.shape[0], bone_count), inputs=[new_label_of, transforms], device=d)
    wp.launch(_split, dim=labels.shape[0], inputs=[dist_a, dist_b, new_label_of, labels], device=d)
    wp.launch(_label_seeds, dim=bone_count, inputs=[new_label_of, seed_b, labels], device=d)
    return outcome


@wp.kernel
def _relabel(labels: wp.array(dtype=wp.int32), mapping: wp.array(dtype=wp.int32)):
    i = wp.tid()
    labels[i] = mapping[labels[i]]


def best_bones(frames, rest, transforms, bone_count: int, out):
    """For each vertex, the ``out.shape[1]`` (<= 8) of the first ``bone_count`` bones that fit it best alone."""
    launch(_best_bones, dim=rest.shape[0], inputs=[frames, rest, transforms, bone_count, out], device=rest.device)


def jittered(values, seed: int, out):
    wp.launch(_jittered, dim=values.shape[0], inputs=[values, seed, out], device=values.device)


#: Threads per cluster of the CUDA segment argmax and sum: the first split level has
#: one cluster of every vertex, and one thread walking a million of them took seconds.
SEGMENT_CHUNKS = 256


def segment_argmax(values, order, offsets, active, out, chunks: int | None = None):
    """``out[j]``: the vertex of cluster j with the largest value (first on ties); -1 where inactive.

    On CUDA each cluster is cut into ``SEGMENT_CHUNKS`` chunks, one thread each,
    then the chunks' winners are compared in order, so the answer is the
    single-pass one. ``chunks`` forces a count (tests).
    """
    device = values.device
    if chunks is None:
        chunks = SEGMENT_CHUNKS if device.is_cuda else 1
    clusters = active.shape[0]
    index = wp.empty((clusters, chunks), dtype=wp.int32, device=device)
    value = wp.empty((clusters, chunks), dtype=wp.float64, device=device)
    wp.launch(_segment_argmax, dim=(clusters, chunks), inputs=[values, order, offsets, active, index, value], device=device)
    wp.launch(_argmax_chunks, dim=clusters, inputs=[index, value, out], device=device)


def segment_sum(values, order, offsets, out, chunks: int | None = None):
    """``out[j]``: the sum of cluster j's values, in a fixed order (chunked on CUDA, see segment_argmax)."""
    device = values.device
    if chunks is None:
        chunks = SEGMENT_CHUNKS if device.is_cuda else 1
    clusters = out.shape[0]
    partial = wp.empty((chunks, clusters, 1), dtype=wp.float64, device=device)
    wp.launch(_segment_sum, dim=(chunks, clusters), inputs=[values, order, offsets, partial], device=device)
    sum_chunks(partial, out.reshape((clusters, 1)))


def split(dist_a, dist_b, new_label_of, labels):
    wp.launch(_split, dim=labels.shape[0], inputs=[dist_a, dist_b, new_label_of, labels], device=labels.device)


def relabel(labels, mapping):
    wp.launch(_relabel, dim=labels.shape[0], inputs=[labels, mapping], device=labels.device)


@wp.kernel
def _hook(adj_offsets: wp.array(dtype=wp.int32), adj: wp.array(dtype=wp.int32), part: wp.array(dtype=wp.int32),
          changed: wp.array(dtype=wp.int32)):  # fmt: skip
    # Labels only decrease and always name a vertex of the same part: races cannot break the fixed point.
    i = wp.tid()
    own = part[i]
    low = own
    for e in range(adj_offsets[i], adj_offsets[i + 1]):
        low = wp.min(low, part[adj[e]])
    if low < own:
        wp.atomic_min(part, own, low)  # hook the root too, so whole trees move at once
        wp.atomic_min(part, i, low)
        changed[0] = 1


@wp.kernel
def _jump(part: wp.array(dtype=wp.int32)):
    i = wp.tid()
    part[i] = part[part[i]]


def mesh_parts(adj_offsets, adj, n: int, device):
    """Per vertex, the lowest vertex index of its connected mesh part (int32 [N] on the device)."""
    part = wp.array(np.arange(n, dtype=np.int32), dtype=wp.int32, device=device)
    changed = wp.zeros(1, dtype=wp.int32, device=device)
    while True:
        changed.zero_()
        wp.launch(_hook, dim=n, inputs=[adj_offsets, adj, part, changed], device=device)
        for _ in range(2):
            wp.launch(_jump, dim=n, inputs=[part], device=device)
        if int(changed.numpy()[0]) == 0:
            break
    # Settled: no vertex has a neighbour with a lower label, so a part's labels are all equal,
    # and equal to its lowest vertex's (which never had a lower one to take): no pointer chains
    # are left. The 32 jumps that followed changed nothing (a quarter of the horse's warm CUDA
    # clustering's launches outside its timed steps, benchmarks/init_phases.py).
    return part
