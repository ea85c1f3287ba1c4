"""Kernels of the clustering initialisation: one bone per vertex.

Clusters are fitted with the same moment + transform kernels as SSDR (one-hot
weights make the Gauss-Seidel update plain Kabsch); these kernels measure how
well a bone predicts a vertex's trajectory, split clusters and move vertices
to the neighbouring cluster that predicts them best.
"""

from __future__ import annotations

import warp as wp

from .launch import launch
from .subspace import _vec8d, keep_best

wp.set_module_options({"enable_backward": False})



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
    errs = _vec8d()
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
    out: wp.array(dtype=wp.int32),
):
    # Vertex with the largest value in each active cluster (first one on ties).
    j = wp.tid()
    best = int(-1)
    if active[j] != 0:
        best_val = wp.float64(0.0)
        for e in range(offsets[j], offsets[j + 1]):
            i = order[e]
            if best < 0 or values[i] > best_val:
                best = i
                best_val = values[i]
    out[j] = best


@wp.kernel
def _segment_sum(
    values: wp.array(dtype=wp.float64),
    order: wp.array(dtype=wp.int32),
    offsets: wp.array(dtype=wp.int32),
    out: wp.array(dtype=wp.float64),
):
    j = wp.tid()
    acc = wp.float64(0.0)
    for e in range(offsets[j], offsets[j + 1]):
        acc += values[order[e]]
    out[j] = acc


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
def _relabel(labels: wp.array(dtype=wp.int32), mapping: wp.array(dtype=wp.int32)):
    i = wp.tid()
    labels[i] = mapping[labels[i]]


def best_bones(frames, rest, transforms, bone_count: int, out):
    """For each vertex, the ``out.shape[1]`` (<= 8) of the first ``bone_count`` bones that fit it best alone."""
    launch(_best_bones, dim=rest.shape[0], inputs=[frames, rest, transforms, bone_count, out], device=rest.device)


def jittered(values, seed: int, out):
    wp.launch(_jittered, dim=values.shape[0], inputs=[values, seed, out], device=values.device)


def segment_argmax(values, order, offsets, active, out):
    wp.launch(_segment_argmax, dim=active.shape[0], inputs=[values, order, offsets, active, out], device=values.device)


def segment_sum(values, order, offsets, out):
    wp.launch(_segment_sum, dim=out.shape[0], inputs=[values, order, offsets, out], device=values.device)


def split(dist_a, dist_b, new_label_of, labels):
    wp.launch(_split, dim=labels.shape[0], inputs=[dist_a, dist_b, new_label_of, labels], device=labels.device)


def relabel(labels, mapping):
    wp.launch(_relabel, dim=labels.shape[0], inputs=[labels, mapping], device=labels.device)
