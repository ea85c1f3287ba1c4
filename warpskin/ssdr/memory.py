"""How much memory a decomposition needs, checked before anything is allocated."""

from __future__ import annotations

from ..resources import MemoryEstimate, check_memory
from . import kernels_moments as km
from . import kernels_subspace as kss

#: Largest trajectory-subspace rank and sample count (:func:`warpskin.ssdr.subspace.build_subspace`).
SUBSPACE_RANK = 48
SUBSPACE_SAMPLES = 2048

_MAT44D = 128  # bytes of one wp.mat44d


def estimate_decompose_memory(
    vertex_count: int,
    frame_count: int,
    bone_count: int,
    max_influences: int,
    *,
    face_corner_count: int = 0,
    global_candidates: int = 4,
    device: str = "cpu",
) -> MemoryEstimate:
    """What :func:`warpskin.decompose` (and writing its result) allocates, in bytes.

    Args:
        vertex_count: N.
        frame_count: T.
        bone_count: B.
        max_influences: K (at most B is used).
        face_corner_count: length of the flattened face index list (mesh edges
            for the neighbour lists).
        global_candidates: best single-bone fits kept per vertex.
        device: ``"cpu"`` or ``"cuda:N"``.

    Returns:
        A :class:`MemoryEstimate`.
    """
    n, t, b = int(vertex_count), int(frame_count), int(bone_count)
    k = max(1, min(int(max_influences), b))
    g = max(1, int(global_candidates))
    e = 2 * max(0, int(face_corner_count))  # directed edges: at most two per face corner
    s = min(n, SUBSPACE_SAMPLES)
    r = min(SUBSPACE_RANK, 3 * t, s)
    width = min(r + 10, 3 * t, s)

    device_bytes = (
        # DeviceAnimation: frames vec3 f32, rest vec3d, trajectory norms, CSR neighbours.
        12 * t * n + 24 * n + 8 * n + 4 * (n + 1) + 4 * e
        # Subspace: sampled frames, basis [T, r] vec3, coefficients [N, r] f32.
        + 12 * t * s + 12 * t * r + 4 * n * r
        # TransformFitter: frame moments [T, B], pair moments [B, B], neighbour tables,
        # slot segments for K influences and for the clustering's single label (2x sort scratch).
        + _MAT44D * (t * b + b * b) + 4 * (b + b * b) + 28 * n * (k + 1)
        # Clustering: labels x2, ones, errors, 3 scratch; transforms [T, B]; Gram; bone basis; fast-init factors;
        # the states after up to 2 merge-split moves (labels, transforms), kept until each is scored.
        + 56 * n + _MAT44D * (t * b + b * b) + 16 * b * r + 32 * b * r + 2 * (4 * n + _MAT44D * t * b)
        # Alternation: indices/weights x2, errors, global candidates, neighbour weights, Gram, bone basis,
        # the transforms' point rows bone-major (the CPU's; counted everywhere, 9.6 MB at 1000 x 100).
        + 24 * n * k + 8 * n + 4 * n * g + 8 * e + _MAT44D * b * b + 16 * b * r + 96 * b * t
    )
    if str(device).startswith("cuda"):
        # Partial tables of the chunked moment sums (kernels_moments.py, kernels_subspace.py).
        device_bytes += (
            # (more chunks at the clustering's few bones, within FRAME_THREADS of 4 frames each)
            min(max(km.FRAME_CHUNKS * t * b, km.FRAME_THREADS * km.FRAME_BLOCK) * _MAT44D, km.FRAME_SCRATCH_BYTES)
            + km.pair_chunks(b, n * k) * _MAT44D * b * b  # largest at the final bone count
            + 32 * b * r * kss.factor_chunks(b, r, n * k)
        )
    host_bytes = (
        # upload: neighbour pairs (int64, stacked, concatenated, unique), offsets, normalised rest.
        64 * e + 8 * n + 48 * n
        # build_subspace: sampled trajectories (f32, f64, reshaped copy) and the randomised SVD.
        + 60 * t * s + 8 * 3 * t * width * 3 + 8 * s * width * 3
        # clustering: identity transforms and host copies of the transforms.
        + 2 * _MAT44D * t * b + 16 * n
        # alternation start and the result: indices/weights, transforms and their world copy, rest.
        + 2 * 12 * n * k + 3 * _MAT44D * t * b + 24 * n
    )
    write_bytes = (
        # the result itself (kept while writing)
        12 * n * k + 2 * _MAT44D * t * b + 24 * n
        # _joint_animation: world, local, inverses, rebuilt (several copies), corner errors.
        + 12 * _MAT44D * t * b
        # root extent per frame ([N, K, 3, 4] f64 gather), the stage in memory and its export.
        + 96 * n * k + 48 * n + 3 * (12 * n + 8 * max(e, 1) + 8 * n * k + 34 * t * b)
    )
    return MemoryEstimate(str(device), int(device_bytes), int(host_bytes), int(write_bytes))


# ------------------------------------------------------------------ what is free


def check_decompose_memory(
    anim, bone_count: int, max_influences: int, device, *, global_candidates: int = 4
) -> MemoryEstimate:
    """:func:`estimate_decompose_memory` for ``anim`` and :func:`check_memory` of it.

    Args:
        anim: the :class:`~warpskin.animation.MeshAnimation` to decompose.
        bone_count, max_influences: B and K.
        device: Warp device or its name.
        global_candidates: as in :func:`warpskin.decompose`.

    Returns:
        The estimate (it fits).

    Raises:
        SolveError: it does not fit.
    """
    estimate = estimate_decompose_memory(
        anim.vertex_count,
        anim.frame_count,
        bone_count,
        max_influences,
        face_corner_count=int(anim.face_indices.shape[0]),
        global_candidates=global_candidates,
        device=str(device),
    )
    check_memory(estimate, anim.source or anim.name)
    return estimate
