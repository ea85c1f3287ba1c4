"""Chunked sums: per-bone (or per-cluster) sums without atomics, deterministic.

A CUDA pass writes one partial table per chunk of each group's slots; :func:`sum_chunks`
adds the tables in chunk order, so the sums do not depend on thread timing.
:func:`chunk_count` sizes the chunks; :func:`scratch_array` keeps the partial tables
between calls (a solver's loop then allocates nothing and can be captured as a graph).
"""

from typing import Any

import warp as wp

from .binaries import OPTIONS

wp.set_module_options(OPTIONS)


# A thread an entry of the summed table, its own module so that the block size goes with the
# kernel. Blocks of 16 spread a small table over the SMs (the horse's two sums a round 0.197 ->
# 0.065 ms each on an H200, benchmarks/results/gpu_h200_s22; 32 and 64 took longer).
@wp.kernel(module="unique", module_options={**OPTIONS, "block_dim": 16})
def _sum_chunks(partial: wp.array3d(dtype=Any), out: wp.array2d(dtype=Any)):
    # out[x, y] = sum over c of partial[c, x, y], in c order (deterministic); any element type.
    x, y = wp.tid()
    total = partial[0, x, y]
    for c in range(1, partial.shape[0]):
        total += partial[c, x, y]
    out[x, y] = total


# Every element type the solvers sum, declared up front: an overload made at the first
# launch would change the module after its first load and compile it twice.
for _element in (wp.float64, wp.vec4d, wp.mat44d):
    wp.overload(_sum_chunks, [wp.array3d(dtype=_element), wp.array2d(dtype=_element)])


def sum_chunks(partial, out):
    """``out[x, y] = sum_c partial[c, x, y]`` for the chunked sums' partial tables (any dtype)."""
    tables = (partial, out)
    if partial.dtype != wp.float64 and partial.is_contiguous and out.is_contiguous:
        # A thread a float64 entry, not a vector or matrix: 16 times the threads for a table of
        # 4x4 moments (the horse's 900 pair moments were 900 threads), the same adds per entry;
        # the horse's clustering's sums 0.89 -> 0.37 ms of kernel on an H100 (gpu_h100_s30).
        tables = _scalar_views(partial, out)
    wp.launch(_sum_chunks, dim=tables[1].shape, inputs=list(tables), device=out.device,
              block_dim=_sum_chunks.module.options["block_dim"])
    return out


_VIEWS: dict = {}


def _scalar_views(partial, out):
    # float64 views [chunks, entries, 1] and [entries, 1] of the two tables, cached by address,
    # shape and type (a view owns nothing; a solver's scratch tables come back at each sum).
    key = (partial.ptr, partial.shape, out.ptr, out.shape, out.dtype, partial.device.alias)
    views = _VIEWS.get(key)
    if views is None:
        if len(_VIEWS) > 256:
            _VIEWS.clear()
        entries = out.size * wp.types.type_size(out.dtype)
        d = out.device
        views = _VIEWS[key] = (
            wp.array(ptr=partial.ptr, dtype=wp.float64, shape=(partial.shape[0], entries, 1), device=d),
            wp.array(ptr=out.ptr, dtype=wp.float64, shape=(entries, 1), device=d),
        )
    return views


def scratch_array(cache: dict | None, key: str, shape: tuple, dtype, device) -> wp.array:
    """A scratch buffer of ``shape``: ``cache[key]`` when it has that shape (kept there),
    else a new one. A solver that passes its own dict allocates once per shape, so its
    loop can be captured as a CUDA graph (no allocation inside the capture)."""
    if cache is None:
        return wp.empty(shape, dtype=dtype, device=device)
    have = cache.get(key)
    if have is None or tuple(have.shape) != tuple(shape) or have.dtype != dtype:
        # Let go of the old buffer first: the clustering grows the bone count one split at a
        # time, and the frame moments' partial tables (chunks x T x B) of the last two sizes were
        # alive together, 297 MB at the peak of 8000 x 400 x 64 for an estimate of 204 MB.
        cache.pop(key, None)
        del have
        have = cache[key] = wp.empty(shape, dtype=dtype, device=device)
    return have


#: Fewest slots a chunk should sum before more chunks pay for the longer summing pass.
MIN_CHUNK_SLOTS = 256


def chunk_count(groups: int, group_slots: int | None, fewest: int, threads: int, most: int) -> int:
    """Chunks per group of a chunked CUDA sum: enough that ``groups`` x chunks reaches
    ``threads``, within [fewest, most], and above ``fewest`` only while each chunk still
    sums ``MIN_CHUNK_SLOTS`` of the group's ``group_slots`` (a small mesh gains nothing)."""
    wanted = min(most, threads // max(groups, 1))
    if group_slots is not None:
        wanted = min(wanted, group_slots // MIN_CHUNK_SLOTS)
    return max(fewest, wanted)
