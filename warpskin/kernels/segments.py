"""Segments: a sparse skinning's influence slots grouped by bone (CSR), :func:`build_segments`.

Every per-bone loop (the moments, the clustering's sums, the two-layer dictionary) walks
its bone's slots in slot order, so sums over a bone are the same on every device and run.
On CUDA a radix sort groups them; on the CPU one counting pass does (the same segments).
"""

from dataclasses import dataclass

import warp as wp

from .binaries import OPTIONS

wp.set_module_options(OPTIONS)


@wp.kernel
def _slot_keys(
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float64),
    bone_count: int,
    keys: wp.array(dtype=wp.int32),
    values: wp.array(dtype=wp.int32),
):
    i, s = wp.tid()
    slot = i * indices.shape[1] + s
    # Empty slots sort after every bone and are never visited.
    key = bone_count
    if weights[i, s] > wp.float64(0.0):
        key = indices[i, s]
    keys[slot] = key
    values[slot] = slot


@wp.kernel
def _lower_bounds(sorted_keys: wp.array(dtype=wp.int32), count: int, offsets: wp.array(dtype=wp.int32)):
    j = wp.tid()
    lo = int(0)
    hi = count
    while lo < hi:
        mid = (lo + hi) // 2
        if sorted_keys[mid] < j:
            lo = mid + 1
        else:
            hi = mid
    offsets[j] = lo


@wp.kernel
def _gather_entries(
    order: wp.array(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float64),
    vertex: wp.array(dtype=wp.int32),
    weight: wp.array(dtype=wp.float64),
):
    e = wp.tid()
    slot = order[e]
    k = weights.shape[1]
    i = slot // k
    vertex[e] = i
    weight[e] = weights[i, slot - i * k]


# Its own module: the CPU's only (CUDA sorts), so that it ships without the shared module's
# cubins changing.
@wp.kernel(module="unique", module_options=dict(OPTIONS))
def _count_segments(
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float64),
    bone_count: int,
    keys: wp.array(dtype=wp.int32),
    order: wp.array(dtype=wp.int32),
    offsets: wp.array(dtype=wp.int32),
    vertex: wp.array(dtype=wp.int32),
    weight: wp.array(dtype=wp.float64),
):
    # The CPU's build_segments in one thread: a stable counting sort of the slots by bone (the
    # radix sort's order exactly: by bone, then by slot; empty slots last), with the bounds and
    # the gather in the same passes. offsets holds the counts, then the starts, then is the
    # scatter's cursor (ending at each bone's end), then is shifted back to the starts.
    k = indices.shape[1]
    for j in range(bone_count + 1):
        offsets[j] = 0
    for i in range(indices.shape[0]):
        for s in range(k):
            if weights[i, s] > wp.float64(0.0):
                b = indices[i, s]
                if b >= 0 and b < bone_count:
                    offsets[b + 1] = offsets[b + 1] + 1
    for j in range(1, bone_count + 1):
        offsets[j] = offsets[j] + offsets[j - 1]
    empty = offsets[bone_count]
    for i in range(indices.shape[0]):
        for s in range(k):
            key = bone_count
            if weights[i, s] > wp.float64(0.0):
                b = indices[i, s]
                if b >= 0 and b < bone_count:
                    key = b
            p = empty
            if key < bone_count:
                p = offsets[key]
                offsets[key] = p + 1
            else:
                empty += 1
            keys[p] = key
            order[p] = i * k + s
            vertex[p] = i
            weight[p] = weights[i, s]
    for jj in range(bone_count - 1):
        j = bone_count - 1 - jj
        offsets[j] = offsets[j - 1]
    offsets[0] = 0


@dataclass
class Segments:
    """Slots of each bone: bone j owns ``order[offsets[j]:offsets[j + 1]]``.

    Attributes:
        order: slot ids (vertex * K + k) sorted by bone, shape [2 * N * K] (radix
            sort scratch doubles it; only the first N * K entries matter).
        offsets: segment starts, shape [bone_count + 1].
        vertex, weight: the vertex and weight of each sorted slot, shape [N * K]
            (so that per-bone loops read them in order).
    """

    order: wp.array
    offsets: wp.array
    keys: wp.array
    vertex: wp.array
    weight: wp.array


def build_segments(indices: wp.array, weights: wp.array, bone_count: int, out: Segments | None = None) -> Segments:
    """Group the non-empty slots of ``indices``/``weights`` [N, K] by bone."""
    n, k = indices.shape
    count = n * k
    device = indices.device
    if out is None or out.keys.shape[0] != 2 * count or out.offsets.shape[0] != bone_count + 1:
        out = Segments(
            order=wp.empty(2 * count, dtype=wp.int32, device=device),
            offsets=wp.empty(bone_count + 1, dtype=wp.int32, device=device),
            keys=wp.empty(2 * count, dtype=wp.int32, device=device),
            vertex=wp.empty(count, dtype=wp.int32, device=device),
            weight=wp.empty(count, dtype=wp.float64, device=device),
        )
    if device.is_cpu:
        # Four launches and a 32-bit radix sort of a few thousand small keys: 1.17 ms a call on
        # 2 cores at 8431 x 4 slots (the horse's solve makes 108); one thread's counting passes,
        # the same segments: 0.68 ms (benchmarks/results/cpu_oneoffs_s26/segments_ab.txt).
        wp.launch(_count_segments, dim=1,
                  inputs=[indices, weights, bone_count, out.keys, out.order, out.offsets, out.vertex, out.weight],
                  device=device)  # fmt: skip
        return out
    wp.launch(_slot_keys, dim=(n, k), inputs=[indices, weights, bone_count, out.keys, out.order], device=device)
    wp.utils.radix_sort_pairs(out.keys, out.order, count)
    wp.launch(_lower_bounds, dim=bone_count + 1, inputs=[out.keys, count, out.offsets], device=device)
    if count:
        wp.launch(_gather_entries, dim=count, inputs=[out.order, weights, out.vertex, out.weight], device=device)
    return out
