"""Joint constraints of the transform update: the skeleton's joints, soft or held, by bone.

Plain device arrays that :func:`kernels_transforms.update_transforms` reads (its Gauss-Seidel
update of bone j adds each of j's joints as one more weighted correspondence, and a held joint
fixes j's pivot); built here from a tree of bones, on the host.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp


@dataclass
class JointConstraints:
    """Per bone, the joints it shares with other bones (CSR by bone), soft or held.

    Bone j's entries ``offsets[j]:offsets[j + 1]`` each hold a rest joint
    position ``points[e]``, the bone ``other[e]`` across that joint, and the
    constraint weight ``weight[e]`` (lambda, in units of vertex weight^2).
    ``pivot_bone[j] >= 0`` holds bone j's joint ``pivot_point[j]`` exactly where
    that bone (its parent) takes it: a bone of fixed length, only rotating.
    ``order`` is the order of the Gauss-Seidel pass over the bones: parents
    before children when joints are held, so a child pivots where its parent
    has just moved.
    """

    offsets: wp.array
    points: wp.array
    other: wp.array
    weight: wp.array
    pivot_bone: wp.array
    pivot_point: wp.array
    order: wp.array

    @staticmethod
    def empty(bone_count: int, device) -> "JointConstraints":
        return JointConstraints(
            offsets=wp.zeros(bone_count + 1, dtype=wp.int32, device=device),
            points=wp.zeros(1, dtype=wp.vec3d, device=device),
            other=wp.zeros(1, dtype=wp.int32, device=device),
            weight=wp.zeros(1, dtype=wp.float64, device=device),
            pivot_bone=wp.full(bone_count, -1, dtype=wp.int32, device=device),
            pivot_point=wp.zeros(bone_count, dtype=wp.vec3d, device=device),
            order=wp.array(np.arange(bone_count, dtype=np.int32), dtype=wp.int32, device=device),
        )

    @staticmethod
    def from_edges(
        bone_count: int, parents, positions, weights, device, *, fixed_lengths: bool = False
    ) -> "JointConstraints":
        """Constraints of a tree: child k's joint ``positions[k]`` ties it to ``parents[k]`` (both ways).

        Args:
            parents: [B] parent bone per bone, -1 for roots.
            positions: [B, 3] rest position of each bone's joint to its parent.
            weights: [B] lambda of each joint.
            fixed_lengths: also hold every child's joint exactly at its parent's
                (the child only rotates about it).
        """
        parents = np.asarray(parents).reshape(-1)
        pivot_bone = np.where(parents >= 0, parents, -1) if fixed_lengths else np.full(bone_count, -1)
        sweep_order = _parents_first(parents) if fixed_lengths else np.arange(bone_count)
        pivot = dict(
            order=wp.array(sweep_order.astype(np.int32), dtype=wp.int32, device=device),
            pivot_bone=wp.array(pivot_bone.astype(np.int32), dtype=wp.int32, device=device),
            pivot_point=wp.array(np.asarray(positions, dtype=np.float64).reshape(bone_count, 3), dtype=wp.vec3d,
                                 device=device),
        )  # fmt: skip
        child = np.flatnonzero(parents >= 0)
        owner = np.concatenate([child, parents[child]])
        other = np.concatenate([parents[child], child])
        points = np.concatenate([positions[child], positions[child]])
        lam = np.concatenate([weights[child], weights[child]])
        order = np.argsort(owner, kind="stable")
        counts = np.bincount(owner, minlength=bone_count)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        if owner.size == 0:
            return JointConstraints.empty(bone_count, device)
        return JointConstraints(
            offsets=wp.array(offsets, dtype=wp.int32, device=device),
            points=wp.array(points[order], dtype=wp.vec3d, device=device),
            other=wp.array(other[order].astype(np.int32), dtype=wp.int32, device=device),
            weight=wp.array(lam[order].astype(np.float64), dtype=wp.float64, device=device),
            **pivot,
        )


def _parents_first(parents: np.ndarray) -> np.ndarray:
    """Every bone once, each after its parent (roots and their trees in index order)."""
    children: dict[int, list[int]] = {}
    for k, p in enumerate(parents):
        children.setdefault(int(p), []).append(k)
    order, stack = [], list(reversed(children.get(-1, [])))
    while stack:
        k = stack.pop()
        order.append(k)
        stack.extend(reversed(children.get(k, [])))
    return np.array(order, dtype=np.int64)
