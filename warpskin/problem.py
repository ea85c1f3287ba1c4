"""The problem every solver shares: input checks, the device upload, spaces.

* Checks: :func:`check_problem` (an animation and the bones asked for),
  :func:`check_rig` (an input rig's skinning: weights, transforms, points).
* Upload: :func:`upload` puts an animation on the device (its frames through
  :func:`frames_to_device`), :func:`upload_rig`
  a rig (its own skinned poses become the frames to fit, :func:`rig_error`
  measures against them); both in normalised
  units: rest box centred, diagonal 1, so float32 frames stay accurate at any
  unit scale and E_RMS = 1000 * RMS.
* Spaces: :func:`to_world` and :func:`from_world` move bone transforms out of
  and into those units.

Orchestration only; the kernels are in :mod:`warpskin.kernels.common`.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import warp as wp

from .animation import MeshAnimation, vertex_adjacency
from .errors import InputError
from .metrics import ErrorStats, stats_from_sums
from .kernels import common as kc
from .model import Skinning
from .resources import cpu_threads

# ------------------------------------------------------------------- checks


def check_problem(anim: MeshAnimation, bones: int, max_influences: int) -> None:
    """Raise :class:`InputError` for bone or influence counts the data cannot support."""
    where = anim.source or anim.name
    if int(bones) < 1:
        raise InputError(f"`bones` must be at least 1, got {bones}")
    if int(max_influences) < 1:
        raise InputError(f"`max_influences` must be at least 1, got {max_influences}")
    if bones > anim.vertex_count:
        raise InputError(f"{bones} bones asked for but the mesh has only {anim.vertex_count} vertices", where)


def check_rig(skinning: Skinning, where: str | None = None) -> None:
    """Raise :class:`InputError` for a rig that cannot be reduced or compressed.

    Args:
        skinning: the rig's weights, transforms and rest points.
        where: the rig's file, for the message.
    """
    sk = skinning
    if sk.vertex_count == 0:
        raise InputError("the mesh has no vertices", where)
    if sk.frame_count == 0:
        raise InputError("the rig has no animation frames", where)
    if sk.indices.shape != sk.weights.shape or sk.indices.shape[0] != sk.vertex_count:
        raise InputError(f"joint indices {sk.indices.shape} and weights {sk.weights.shape} do not match", where)
    if not (np.isfinite(sk.weights).all() and np.isfinite(sk.transforms).all() and np.isfinite(sk.rest).all()):
        raise InputError("the rig has NaN or infinite weights, transforms or points", where)
    if (sk.weights < 0.0).any():
        raise InputError("the rig has negative skinning weights", where)
    used = sk.weights > 0.0
    if ((sk.indices < 0) | (sk.indices >= sk.bone_count))[used].any():
        raise InputError(f"a weighted joint index is outside [0, {sk.bone_count})", where)
    totals = sk.weights.sum(axis=1)
    bad = np.flatnonzero(np.abs(totals - 1.0) > 1e-4)
    if bad.size:
        raise InputError(f"the weights of vertex {int(bad[0])} sum to {totals[bad[0]]:.6g}, not 1", where)
    if float(np.linalg.norm(sk.rest.max(axis=0) - sk.rest.min(axis=0))) <= 0.0:
        raise InputError("the rest pose has zero extent (all points coincide)", where)


# ------------------------------------------------------------------- upload


@dataclass
class DeviceAnimation:
    """An animation on the device, in normalised units.

    Attributes:
        frames: poses, [T, N] vec3 (float32), ``(p - center) / scale``.
        rest: rest points, [N] vec3d.
        traj_sq: ``sum_t |v'_ti|^2`` per vertex, [N] float64.
        adj_offsets, adj: one-ring neighbours in CSR form (int32).
        center, scale: the normalisation (scale = rest bounding-box diagonal).
    """

    frames: wp.array
    rest: wp.array
    traj_sq: wp.array
    adj_offsets: wp.array
    adj: wp.array
    center: np.ndarray
    scale: float

    @property
    def device(self):
        return self.rest.device

    @property
    def vertex_count(self) -> int:
        return self.rest.shape[0]

    @property
    def frame_count(self) -> int:
        return self.frames.shape[0]


@dataclass
class DeviceRig:
    """An input rig on the device, in normalised units.

    Attributes:
        data: ``frames`` are the rig's own skinned poses [T, N] (float32), with
            rest, trajectory norms and mesh adjacency as for an animation.
        transforms: the rig's skinning transforms, [T, B] mat44d, normalised.
        indices, weights: the rig's sparse weights, [N, K] int32 / float64
            (unused slots: index 0, weight 0).
    """

    data: DeviceAnimation
    transforms: wp.array
    indices: wp.array
    weights: wp.array

    @property
    def device(self):
        return self.data.device


def normalisation(rest: np.ndarray) -> tuple[np.ndarray, float]:
    """``(center, scale)``: the rest bounding box's centre and diagonal."""
    lo, hi = rest.min(axis=0), rest.max(axis=0)
    return 0.5 * (lo + hi), float(np.linalg.norm(hi - lo))


def upload(anim: MeshAnimation, device) -> DeviceAnimation:
    """Copy ``anim`` to ``device`` and normalise it there.

    Raises:
        InputError: a frame holds NaN or infinite points (checked on the device, in the
            normalising pass: callers validate ``anim`` with ``frames=False``).
    """
    center, scale = normalisation(anim.rest)
    # The mesh's one-ring lists are host work: built while the frames go up (0.3 s at 1M vertices).
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="warpskin-adjacency") as pool:
        adjacency = pool.submit(vertex_adjacency, anim.face_counts, anim.face_indices, anim.vertex_count)
        frames = frames_to_device(anim.frames, device)
        anim.refuse_frames(kc.normalise_in_place(frames, center.astype(np.float32), 1.0 / scale))
        rest = wp.array((anim.rest - center) / scale, dtype=wp.vec3d, device=device)
        offsets, neighbours = adjacency.result()
    return _device_animation(frames, rest, offsets, neighbours, center, scale)


def normalised_frames(anim: MeshAnimation, vertices: np.ndarray) -> np.ndarray:
    """The frames [T, n, 3] of ``vertices`` as :func:`upload` puts them on the device, bit for
    bit (the same float32 ``(p - center) * inv_scale``), from the host's copy: for host work
    on a few vertices that need not wait for, or copy back, the device's frames."""
    center, scale = normalisation(anim.rest)
    inv_scale = np.float32(1.0 / scale)
    return (np.asarray(anim.frames[:, vertices], np.float32) - center.astype(np.float32)) * inv_scale


#: Bytes of one pinned staging buffer of :func:`frames_to_device` (three, allocated by each call:
#: 3 x 128 MiB took 0.31 s to pin on session 16's H100 host, 3 x 64 MiB 0.09 s; 11.2 GiB then went
#: up in 0.76 s at 64 MiB, 0.80 s at 32, 0.82 s at 128, 0.92 s at 16: ``benchmarks/results/gpu_h100_s16/upload``).
UPLOAD_CHUNK_BYTES = 1 << 26
#: Smaller frames go up in one plain copy.
UPLOAD_STAGED_BYTES = 1 << 29


def frames_to_device(frames: np.ndarray, device) -> wp.array:
    """float32 frames [T, N, 3] as a [T, N] vec3 array on ``device``.

    Big frames go to a CUDA device through pinned buffers that the host's cores fill
    side by side while the card copies the last one: a copy from pageable memory is
    staged by the driver on one thread. 11.2 GiB on the H100's host: 1.21 s plain,
    0.54 s staged in session 14; 1.91 s and 0.76 s on session 16's (``benchmarks/upload.py``).
    """
    device = wp.get_device(device)
    frames = np.ascontiguousarray(frames, dtype=np.float32)
    if not device.is_cuda or frames.nbytes < UPLOAD_STAGED_BYTES:
        return wp.array(frames, dtype=wp.vec3, device=device)
    t, n = frames.shape[0], frames.shape[1]
    flat = frames.reshape(-1, 3)
    out = wp.empty(t * n, dtype=wp.vec3, device=device)
    rows = max(1, UPLOAD_CHUNK_BYTES // 12)
    stages = [wp.empty(rows, dtype=wp.vec3, device="cpu", pinned=True) for _ in range(3)]
    done: list = [None] * len(stages)
    threads = cpu_threads()
    pieces = max(1, min(threads, 8))

    def fill(view: np.ndarray, start: int, stop: int) -> None:
        np.copyto(view[: stop - start], flat[start:stop])

    with ThreadPoolExecutor(max_workers=pieces, thread_name_prefix="warpskin-upload") as pool:
        for k, start in enumerate(range(0, flat.shape[0], rows)):
            stop = min(start + rows, flat.shape[0])
            slot = k % len(stages)
            if done[slot] is not None:
                wp.synchronize_event(done[slot])  # the card has read this buffer: refill it
            view = stages[slot].numpy().reshape(-1, 3)
            cuts = np.linspace(start, stop, pieces + 1).astype(np.int64)
            list(pool.map(lambda c: fill(view[c[0] - start:], c[0], c[1]), zip(cuts[:-1], cuts[1:])))
            wp.copy(out, stages[slot], dest_offset=start, src_offset=0, count=stop - start, stream=device.stream)
            done[slot] = device.stream.record_event()
    wp.synchronize_device(device)
    return out.reshape((t, n))


def upload_rig(skinning: Skinning, device, face_counts=None, face_indices=None) -> DeviceRig:
    """Copy a rig to ``device``, normalise it and skin its poses there (the target of
    reduction and compression). Without faces the mesh has no adjacency."""
    sk = skinning
    center, scale = normalisation(sk.rest)
    rest = wp.array((sk.rest - center) / scale, dtype=wp.vec3d, device=device)
    transforms = wp.array(from_world(sk.transforms, center, scale), dtype=wp.mat44d, device=device)
    weights_np = np.ascontiguousarray(sk.weights, dtype=np.float64)
    indices_np = np.where(weights_np > 0.0, sk.indices, 0).astype(np.int32)
    indices = wp.array(indices_np, dtype=wp.int32, device=device)
    weights = wp.array(weights_np, dtype=wp.float64, device=device)
    frames = kc.skin_sparse(rest, indices, weights, transforms)
    if face_counts is None or face_indices is None:
        offsets, neighbours = np.zeros(rest.shape[0] + 1, np.int32), np.zeros(0, np.int32)
    else:
        offsets, neighbours = vertex_adjacency(face_counts, face_indices, rest.shape[0])
    data = _device_animation(frames, rest, offsets, neighbours, center, scale)
    return DeviceRig(data, transforms, indices, weights)


def _device_animation(frames, rest, offsets, neighbours, center, scale) -> DeviceAnimation:
    """Trajectory norms and the mesh's one-ring lists (CSR) beside normalised frames and rest points."""
    device = rest.device
    return DeviceAnimation(
        frames=frames,
        rest=rest,
        traj_sq=kc.trajectory_norms(frames),
        adj_offsets=wp.array(offsets, dtype=wp.int32, device=device),
        adj=wp.array(neighbours if neighbours.size else np.zeros(1, np.int32), dtype=wp.int32, device=device),
        center=center,
        scale=scale,
    )


def rig_error(rig: DeviceRig, indices: np.ndarray | wp.array, weights: np.ndarray | wp.array) -> ErrorStats:
    """Error of sparse weights (with the rig's transforms) against the rig's own poses (E_RMS scale)."""
    d = rig.device
    if isinstance(indices, np.ndarray):
        indices = wp.array(np.ascontiguousarray(indices, dtype=np.int32), dtype=wp.int32, device=d)
        weights = wp.array(np.ascontiguousarray(weights, dtype=np.float64), dtype=wp.float64, device=d)
    data = rig.data
    sq_sum, sq_max = kc.skin_errors(data.frames, data.rest, indices, weights, rig.transforms)
    return stats_from_sums(sq_sum, float(np.sqrt(sq_max.max(initial=0.0))), data.vertex_count, 1.0)


# ------------------------------------------------------------------- spaces


def to_world(transforms: np.ndarray, center: np.ndarray, scale: float) -> np.ndarray:
    """Undo the normalisation: ``A M A^-1`` with ``A = [scale I, center; 0, 1]``."""
    out = transforms.copy()
    r = transforms[..., :3, :3]
    out[..., :3, 3] = scale * transforms[..., :3, 3] + center - r @ center
    out[..., 3, :] = (0.0, 0.0, 0.0, 1.0)
    return out


def from_world(transforms: np.ndarray, center: np.ndarray, scale: float) -> np.ndarray:
    """Transforms into normalised units: ``A^-1 M A`` (the inverse of :func:`to_world`)."""
    out = np.array(transforms, dtype=np.float64, copy=True)
    r = out[..., :3, :3]
    out[..., :3, 3] = (out[..., :3, 3] + r @ center - center) / scale
    return out
