"""Influence slots grouped by bone (CSR), so per-bone sums need no atomics.

A slot is one (vertex, k) entry of the [N, K] sparse weights. Sorting slot ids
by bone with a stable radix sort keeps ascending vertex order inside every
bone, so the per-bone sums built on it are deterministic on every device.
"""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

wp.set_module_options({"enable_backward": False})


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
    wp.launch(_slot_keys, dim=(n, k), inputs=[indices, weights, bone_count, out.keys, out.order], device=device)
    wp.utils.radix_sort_pairs(out.keys, out.order, count)
    wp.launch(_lower_bounds, dim=bone_count + 1, inputs=[out.keys, count, out.offsets], device=device)
    if count:
        wp.launch(_gather_entries, dim=count, inputs=[out.order, weights, out.vertex, out.weight], device=device)
    return out
