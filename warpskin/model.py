"""What the solvers produce: skinning weights, bone transforms, a skeleton.

Plain numpy data holders; :mod:`warpskin.io.usd_write` writes them as UsdSkel.

Conventions (used everywhere in warpskin):
    * Matrices act on column vectors: ``p' = M @ [p; 1]``.
    * ``Skinning.transforms[t, j]`` is the *skinning* transform of bone j at
      frame t: it maps rest-pose points to posed points directly, so
      linear blend skinning is ``v'_ti = sum_k w_ik M_t,idx_ik [v_i; 1]``.
    * ``Skeleton.bind_transforms[j]`` is joint j's world transform in the rest
      pose; its world transform at frame t is ``transforms[t, j] @ bind[j]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .animation import MeshAnimation
from .report import Report


@dataclass
class Skinning:
    """A K-sparse linear blend skinning model.

    Attributes:
        rest: rest points, shape [vertex_count, 3], float64.
        indices: bone of each influence slot, shape [vertex_count, K], int32.
        weights: weight of each slot, shape [vertex_count, K], float64; every row
            is non-negative and sums to one; unused slots have weight 0.
        transforms: skinning transforms, shape [frame_count, bone_count, 4, 4], float64.
    """

    rest: np.ndarray
    indices: np.ndarray
    weights: np.ndarray
    transforms: np.ndarray

    @property
    def vertex_count(self) -> int:
        return int(self.rest.shape[0])

    @property
    def bone_count(self) -> int:
        return int(self.transforms.shape[1])

    @property
    def frame_count(self) -> int:
        return int(self.transforms.shape[0])

    @property
    def max_influences(self) -> int:
        return int(self.indices.shape[1])

    def dense_weights(self) -> np.ndarray:
        """Weights as a dense matrix, shape [vertex_count, bone_count]."""
        dense = np.zeros((self.vertex_count, self.bone_count))
        rows = np.repeat(np.arange(self.vertex_count), self.max_influences)
        np.add.at(dense, (rows, self.indices.reshape(-1)), self.weights.reshape(-1))
        return dense

    def skin(self) -> np.ndarray:
        """Reconstructed poses by plain numpy LBS, shape [frame_count, vertex_count, 3].

        A slow, obviously-correct reference; solvers use the Warp kernels.
        """
        rest_h = np.concatenate([self.rest, np.ones((self.vertex_count, 1))], axis=1)
        out = np.zeros((self.frame_count, self.vertex_count, 3))
        for k in range(self.max_influences):
            m = self.transforms[:, self.indices[:, k], :3, :]  # [T, N, 3, 4]
            out += self.weights[None, :, k, None] * np.einsum("tnij,nj->tni", m, rest_h)
        return out


@dataclass
class Skeleton:
    """Joints of a rig, parents before children.

    Attributes:
        joint_names: one name per joint (a valid USD identifier).
        parents: parent joint index, -1 for a root, shape [bone_count], int32.
        bind_transforms: joint world transforms in the rest pose, shape [bone_count, 4, 4].
    """

    joint_names: list[str]
    parents: np.ndarray
    bind_transforms: np.ndarray

    @property
    def joint_count(self) -> int:
        return len(self.joint_names)

    def joint_paths(self) -> list[str]:
        """UsdSkel joint paths ("root/child/...") encoding the hierarchy."""
        paths: list[str] = []
        for j, name in enumerate(self.joint_names):
            p = int(self.parents[j])
            paths.append(name if p < 0 else f"{paths[p]}/{name}")
        return paths

    @staticmethod
    def free_bones(centers: np.ndarray, prefix: str = "bone") -> "Skeleton":
        """Unparented joints, one per bone, placed at the given rest positions [B, 3]."""
        count = centers.shape[0]
        bind = np.tile(np.eye(4), (count, 1, 1))
        bind[:, :3, 3] = centers
        width = max(2, len(str(count - 1)))
        names = [f"{prefix}_{j:0{width}d}" for j in range(count)]
        return Skeleton(names, np.full(count, -1, np.int32), bind)


@dataclass
class Decomposition:
    """Result of :func:`warpskin.decompose`: the model, its rig and how well it fits.

    Attributes:
        animation: the input the model was fitted to (topology, time codes, units).
        skinning: weights and per-frame bone transforms.
        skeleton: the joints the bones are written as.
        report: figures of the run (:class:`~warpskin.report.Report`; ``None`` for a
            rig read from a file).
    """

    animation: MeshAnimation
    skinning: Skinning
    skeleton: Skeleton
    report: Report | None = None
    #: The two-layer factors when the model came from :func:`warpskin.compress`
    #: (``skinning`` then holds their product D·A as ordinary sparse weights).
    two_layer: "TwoLayer | None" = None
    #: Corrective blend shapes applied in rest space before skinning
    #: (:func:`warpskin.ssdr.correctives.fit_correctives`); written as UsdSkel BlendShapes.
    correctives: "Correctives | None" = None
    #: Per frame, the bounds [(min), (max)] of ``skinning``'s LBS, float32 [T, 2, 3]: set by the
    #: jobs (:mod:`warpskin.pipeline`) from a Warp pass just before writing, for the SkelRoot's
    #: extent; None elsewhere, and the writer computes them (a result whose skinning changes
    #: afterwards must drop them).
    bounds: "np.ndarray | None" = None


@dataclass
class Correctives:
    """Rank-R corrective blend shapes (EigenSkin style), applied in rest space before skinning.

    Frame t's rest point i becomes ``v_i + sum_s weights[t, s] offsets[s, i]``
    and is then skinned as usual, which is what UsdSkel does with BlendShape
    offsets and a SkelAnimation's ``blendShapeWeights``::

        v'_ti = sum_j w_ij M_tj [v_i + delta_ti; 1],   delta_ti = sum_s c_ts d_si

    Attributes:
        offsets: d, shape [R, vertex_count, 3], float64, in the animation's units;
            exact zeros where a shape does not move a vertex (written sparse).
        weights: c, shape [frame_count, R], float64 (one row per frame of every take).
        names: one valid USD identifier per shape.
    """

    offsets: np.ndarray
    weights: np.ndarray
    names: list[str]

    @property
    def rank(self) -> int:
        return int(self.offsets.shape[0])

    def deltas(self) -> np.ndarray:
        """Per-frame rest-space offsets ``C D``, shape [frame_count, vertex_count, 3]."""
        return np.einsum("ts,snc->tnc", self.weights, self.offsets)

    def point_indices(self, shape: int) -> np.ndarray:
        """Vertices shape ``shape`` moves (its nonzero offsets), int32."""
        return np.flatnonzero(np.any(self.offsets[shape] != 0.0, axis=1)).astype(np.int32)

    def floats(self) -> int:
        """Stored floats: the nonzero offsets (3 each) plus one weight per shape and frame."""
        moved = int(np.any(self.offsets != 0.0, axis=2).sum())
        return 3 * moved + int(self.weights.size)

    def skin(self, skinning: Skinning) -> np.ndarray:
        """Reconstructed poses with the correction (numpy reference), [frame_count, vertex_count, 3]."""
        deltas = self.deltas()
        out = np.zeros_like(deltas)
        for k in range(skinning.max_influences):
            m = skinning.transforms[:, skinning.indices[:, k]]  # [T, N, 4, 4]
            posed = np.einsum("tnij,tnj->tni", m[..., :3, :3], skinning.rest[None] + deltas) + m[..., :3, 3]
            out += skinning.weights[None, :, k, None] * posed
        return out


@dataclass
class TwoLayer:
    """Two-layer skinning (Le & Deng 2013): weights ``W ≈ D A`` through virtual bones.

    Virtual bone v moves as the blend of master bones ``N_tv = sum_j D_jv M_tj``;
    vertex i is skinned by two virtual bones:
    ``v'_ti = sum_s coefficients[i, s] N_t,indices[i, s] [v_i; 1]``.

    Attributes:
        rest: rest points, shape [vertex_count, 3], float64.
        dictionary: D, shape [bone_count, virtual_bone_count], float64; every
            column is non-negative and sums to one.
        indices: the two virtual bones of each vertex, shape [vertex_count, 2],
            int32, distinct.
        coefficients: their coefficients, shape [vertex_count, 2], float64;
            rows sum to one, so D·A is affine and rigid motion stays exact.
            A coefficient is 0 only where a vertex sits on one virtual bone; it
            may be negative where D·A stays non-negative.
        transforms: master bone skinning transforms, shape [frame_count, bone_count, 4, 4].
    """

    rest: np.ndarray
    dictionary: np.ndarray
    indices: np.ndarray
    coefficients: np.ndarray
    transforms: np.ndarray

    @property
    def vertex_count(self) -> int:
        return int(self.rest.shape[0])

    @property
    def bone_count(self) -> int:
        return int(self.dictionary.shape[0])

    @property
    def virtual_bone_count(self) -> int:
        return int(self.dictionary.shape[1])

    @property
    def frame_count(self) -> int:
        return int(self.transforms.shape[0])

    def card(self) -> int:
        """Stored weights, card(D) + card(A): nonzeros of D plus two slots per vertex."""
        return int(np.count_nonzero(self.dictionary)) + 2 * self.vertex_count

    def dense_weights(self) -> np.ndarray:
        """The product D·A as a dense matrix, shape [vertex_count, bone_count]."""
        d_t = self.dictionary.T
        a = self.coefficients
        return a[:, 0, None] * d_t[self.indices[:, 0]] + a[:, 1, None] * d_t[self.indices[:, 1]]

    def skinning(self) -> Skinning:
        """The product D·A as ordinary sparse LBS weights (every nonzero kept, largest first).

        Entries within 1e-12 of zero (round-off) are dropped; the rest are kept
        exactly, so ``skinning().skin()`` equals :meth:`skin`.
        """
        dense = self.dense_weights()
        dense = np.where(np.abs(dense) > 1e-12, dense, 0.0)
        k = max(1, int((dense != 0.0).sum(axis=1).max(initial=0)))
        order = np.argsort(-np.abs(dense), axis=1, kind="stable")[:, :k]
        weights = np.take_along_axis(dense, order, axis=1)
        indices = np.where(weights != 0.0, order, 0).astype(np.int32)
        return Skinning(self.rest.copy(), indices, weights, self.transforms.copy())

    def dictionary_slots(self) -> tuple[np.ndarray, np.ndarray]:
        """D column by column as fixed slots, largest weight first (how it is stored in USD).

        Returns:
            (joints [virtual_bone_count, c] int32, weights [virtual_bone_count, c] float64)
            with c the most nonzeros of a column; unused slots have joint 0, weight 0.
        """
        d_t = np.where(self.dictionary.T > 0.0, self.dictionary.T, 0.0)
        c = max(1, int((d_t > 0.0).sum(axis=1).max(initial=0)))
        order = np.argsort(-d_t, axis=1, kind="stable")[:, :c]
        weights = np.take_along_axis(d_t, order, axis=1)
        return np.where(weights > 0.0, order, 0).astype(np.int32), weights

    def virtual_transforms(self) -> np.ndarray:
        """``N_tv = sum_j D_jv M_tj``, shape [frame_count, virtual_bone_count, 4, 4]."""
        return np.einsum("jv,tjab->tvab", self.dictionary, self.transforms)

    def skin(self) -> np.ndarray:
        """Reconstructed poses by plain numpy two-layer skinning, shape [frame_count, vertex_count, 3].

        A slow, obviously-correct reference; playback uses the Warp kernels.
        """
        rest_h = np.concatenate([self.rest, np.ones((self.vertex_count, 1))], axis=1)
        virtual = self.virtual_transforms()
        out = np.zeros((self.frame_count, self.vertex_count, 3))
        for s in range(2):
            m = virtual[:, self.indices[:, s], :3, :]  # [T, N, 3, 4]
            out += self.coefficients[None, :, s, None] * np.einsum("tnij,nj->tni", m, rest_h)
        return out
