"""The weight step's smoothness: edge weights of the rigidness Laplacian (Le & Deng 2014).

Used by skeleton extraction and by the weight fits for given rigs.

Edge (i, k) gets ``d_ik = 1 / sqrt(mean_t (|v'_ti - v'_tk| - |v_i - v_k|)^2)``:
an edge whose length never changes is rigid and pulls its two vertices'
weights together hard; a stretching edge (a joint) barely does. Rows are
normalised and scaled, so the per-vertex weight solve can add
``sum_k a_ik`` to its Gram diagonal and ``sum_k a_ik w_k`` to its right side.
"""

import warp as wp

from ..kernels.binaries import OPTIONS
from ..kernels.launch import launch

wp.set_module_options(OPTIONS)


@wp.kernel
def _rigidness_weights(
    offset: int,
    frames: wp.array2d(dtype=wp.vec3),
    rest: wp.array(dtype=wp.vec3d),
    adj_offsets: wp.array(dtype=wp.int32),
    adj: wp.array(dtype=wp.int32),
    strength: wp.float64,
    floor: wp.float64,
    out: wp.array(dtype=wp.float64),
):
    i = wp.tid() + offset
    t_count = frames.shape[0]
    total = wp.float64(0.0)
    for e in range(adj_offsets[i], adj_offsets[i + 1]):
        k = adj[e]
        rest_len = wp.length(rest[i] - rest[k])
        acc = wp.float64(0.0)
        for t in range(t_count):
            d = wp.length(wp.vec3d(frames[t, i]) - wp.vec3d(frames[t, k])) - rest_len
            acc += d * d
        # floor: a length change below it counts as rigid (no division by ~0).
        rigid = wp.float64(1.0) / wp.sqrt(acc / wp.float64(t_count) + floor * floor)
        out[e] = rigid
        total += rigid
    if total > wp.float64(0.0):
        for e in range(adj_offsets[i], adj_offsets[i + 1]):
            out[e] = strength * out[e] / total


def rigidness_weights(frames, rest, adj_offsets, adj, strength: float, floor: float, out=None):
    """Per adjacency entry, ``strength * d_ik / sum_k d_ik`` (rows sum to ``strength``), float64."""
    if out is None:
        out = wp.zeros(max(adj.shape[0], 1), dtype=wp.float64, device=rest.device)
    launch(
        _rigidness_weights,
        dim=rest.shape[0],
        inputs=[frames, rest, adj_offsets, adj, float(strength), float(floor), out],
        device=rest.device,
    )
    return out
