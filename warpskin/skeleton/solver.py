"""Part II: skeleton extraction from mesh sequences (Le & Deng 2014).

Energy ``E = E_D + omega E_S + lambda E_J``: the SSDR data term, weight
smoothness over the rigidness Laplacian, and joint constraints that keep each
child bone's joint where its parent takes it. Starting from more bones than
needed, the loop alternates:

1. prune bones whose influence ``sum_i w_ij^2`` fell below a fraction of the largest;
2. topology: joint cost ``g(j, k) = sum_t |(M_tj - M_tk)[o_jk; 1]|^2 / sum_i w_ij w_ik``
   for bones that share vertices, a minimum spanning tree, the tree's centre as root;
3. joint positions (Anguelov et al. 2004):
   ``min_o sum_t |(M_tj - M_tk)[o; 1]|^2 + mu |(c_j + c_k) / 2 - o|^2``;
4. transforms with the joint constraints (Part I's transform step), per frame;
5. weights with smoothness (Part I's weight step, edge weights from ``kernels.py``), per vertex;

until the tree and the error settle. Steps 2-3 are small dense algebra on
B x B tables (numpy); everything per vertex or per frame is a Warp kernel.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np
import warp as wp

from ..animation import MeshAnimation, as_animation
from ..device import init_warp
from ..kernels.common import skin_errors
from ..metrics import e_rms_from_sum, stats_from_sums
from ..model import Decomposition, Skeleton, Skinning
from ..problem import check_problem, to_world, upload
from ..report import SkeletonReport
from ..ssdr.clustering import cluster_bones
from ..ssdr.kernels_moments import transform_gram
from ..ssdr.joints import JointConstraints
from ..ssdr.steps import TransformFitter, WeightStep
from ..ssdr.subspace import SCREEN_RANK, build_subspace
from ..ssdr.kernels_smoothness import rigidness_weights
from .topology import bone_length_change, joint_solve, spanning_tree, tree_order


#: Most rounds with held joints after the tree has settled (``fixed_lengths``).
HOLD_ROUNDS = 20


def default_start_bones(vertex_count: int) -> int:
    """Over-complete start when no count is given: enough for a full body, never more than N/8."""
    return int(max(2, min(60, vertex_count // 8)))


def extract_skeleton(
    anim: MeshAnimation | list[MeshAnimation],
    bones: int | None = None,
    *,
    max_influences: int = 4,
    iterations: int = 40,
    tolerance: float = 1e-4,
    device: str = "cpu",
    seed: int = 0,
    smoothness: float = 0.01,
    joint_weight: float = 0.5,
    joint_prior: float = 1e-4,
    prune: float = 1e-2,
    merge_angle: float = 1.0,
    merge_tolerance: float = 0.05,
    fixed_lengths: bool = False,
    transform_sweeps: int = 2,
    init_rounds: int = 10,
    screen_rank: int | None = None,
    callback: Callable[[int, float], None] | None = None,
) -> Decomposition:
    """A joint hierarchy, its per-frame motion and smooth K-sparse weights from the animation alone.

    Args:
        anim: the animation (see :func:`warpskin.load_animation`), or a list of takes
            of one character (as in :func:`warpskin.decompose`).
        bones: bones to start from (an upper bound: redundant ones are pruned);
            default :func:`default_start_bones`.
        max_influences: K, the most joints per vertex.
        iterations: most rounds of the loop.
        tolerance: stop when the tree is unchanged and a round lowers the
            squared error by less than this fraction.
        device: ``"cpu"`` or ``"cuda:0"``.
        seed: seeds the clustering.
        smoothness: omega, the weight smoothness (relative to the data term of
            an average vertex).
        joint_weight: lambda, how hard joints hold together (in vertices'
            worth of data per joint).
        joint_prior: mu, the pull of a joint towards its two bones' centroids
            (relative, keeps joints of near-rigid pairs well placed).
        prune: drop a bone whose ``sum_i w_ij^2`` is below this fraction of the largest.
        merge_angle: merge a bone into its parent when its joint articulates
            less than this (RMS degrees over the animation, see
            ``SkeletonSolver.merge_rigid``): a joint that does not move is a
            redundant split (0: never merge).
        merge_tolerance: also merge a bone when following its parent rigidly
            would cost its vertices less than this fraction of the current
            squared error (0: never).
        fixed_lengths: bones of constant length: once the tree has settled with
            soft joints, up to :data:`HOLD_ROUNDS` more rounds hold every child's
            joint exactly where its parent takes it (each joint placed where its
            bone's vertices fit best), so below the root the joints only rotate
            (their local translations are the rest offsets at every frame).
        transform_sweeps, init_rounds, screen_rank: as in :func:`warpskin.decompose`.
        callback: ``callback(iteration, e_rms)`` after every round.

    Returns:
        A :class:`Decomposition` whose :class:`Skeleton` has real parents
        (parents before children), bind transforms at the joints, and whose
        report adds ``joints``, ``start_bones``, ``bone_length_change`` (largest
        change of a bone's length over the animation, as a fraction of the
        rest bounding-box diagonal) and ``root``.
    """
    start = time.perf_counter()
    anim = as_animation(anim).validate(frames=False)  # the frames: checked by upload()
    n = anim.vertex_count
    b0 = int(bones) if bones is not None else default_start_bones(n)
    check_problem(anim, b0, max_influences)
    k = int(min(max_influences, b0))
    dev = init_warp(device)
    with wp.ScopedDevice(dev):
        data = upload(anim, dev)
        # As in decompose: the clustering ranks bones in more directions where the trajectories need them.
        subspace = build_subspace(data, keep=screen_rank or "auto")
        fitter = TransformFitter(data, b0)
        labels, transforms = cluster_bones(
            data, b0, seed=seed, rounds=init_rounds, fitter=fitter, subspace=subspace,
            screen_rank=screen_rank or subspace.screen_rank,
        )  # fmt: skip
        state = SkeletonSolver(data, subspace, fitter, labels, transforms, b0, k,
                               screen_rank or min(SCREEN_RANK, subspace.rank))  # fmt: skip
        state.set_smoothness(smoothness)
        history: list[float] = []
        clock: list[float] = []
        loop_start = time.perf_counter()
        prev = None
        topology = None
        rounds = 0
        for it in range(max(int(iterations), 1)):
            if it > 0:
                state.prune(prune)
                topology_now = state.topology(joint_prior)
                live = int(state.alive_host.sum())
                # Merges wait for the fit to settle, then go a few at a time.
                if it >= 8 and state.merge_rigid(np.radians(merge_angle), merge_tolerance, prev, max(1, live // 10)):
                    # The tree lost bones: rebuild it on the merged weights.
                    state.prune(prune)
                    topology_now = state.topology(joint_prior)
                state.update_transforms(joint_weight, transform_sweeps)
                stable = topology is not None and np.array_equal(topology_now, topology)
                topology = topology_now
            else:
                stable = False
            sq = state.update_weights()
            e_rms = e_rms_from_sum(sq, n, data.frame_count)
            history.append(e_rms)
            clock.append(time.perf_counter() - loop_start)
            rounds = it + 1
            if callback is not None:
                callback(rounds, e_rms)
            if stable and prev is not None and abs(prev - sq) <= tolerance * prev:
                break
            prev = sq
        if fixed_lengths:
            # The tree found with soft joints, then held: rotations only below the root,
            # weights re-fitted to the held motion.
            prev = None
            state.prune(None)
            state.topology(joint_prior)  # the tree and its joints, fixed from here on
            for _ in range(HOLD_ROUNDS):
                state.prune(None)
                state.place_held_joints()
                state.update_transforms(joint_weight, transform_sweeps, fixed_lengths=True)
                sq = state.update_weights()
                e_rms = e_rms_from_sum(sq, n, data.frame_count)
                history.append(e_rms)
                clock.append(time.perf_counter() - loop_start)
                rounds += 1
                if callback is not None:
                    callback(rounds, e_rms)
                if prev is not None and abs(prev - sq) <= tolerance * prev:
                    break
                prev = sq
        # The weights were solved last: fit the motion (and joints) to them once more.
        state.prune(None)
        if not fixed_lengths:
            state.topology(joint_prior)
        state.update_transforms(joint_weight, transform_sweeps, fixed_lengths)
        if fixed_lengths:
            state.hold_joints()
        result = state.finish(anim)
    sq_sum, sq_max = result.pop("errors")
    stats = stats_from_sums(sq_sum, float(np.sqrt(sq_max.max())), n, 1.0)
    skinning, skeleton = result["skinning"], result["skeleton"]
    report = SkeletonReport(
        e_rms=stats.e_rms, max_error=stats.max_error, frame_e_rms=[float(x) for x in stats.frame_e_rms],
        history=history, history_seconds=clock, vertices=n, frames=anim.frame_count,
        bones=skeleton.joint_count, joints=skeleton.joint_count, start_bones=b0, max_influences=k,
        iterations=rounds, tolerance=tolerance, seed=seed, device=str(dev),
        root=skeleton.joint_names[int(np.flatnonzero(skeleton.parents < 0)[0])],
        bone_length_change=bone_length_change(skinning, skeleton, anim.bbox_diagonal()),
        smoothness=smoothness, joint_weight=joint_weight, fixed_lengths=fixed_lengths,
        seconds=time.perf_counter() - start,
    )  # fmt: skip
    return Decomposition(anim, skinning, skeleton, report)


class SkeletonSolver:
    """The extraction loop's state on the device: the weight step (with the
    smoothness weights), the transforms, which bones live, and the current tree.
    :func:`extract_skeleton` runs it."""

    def __init__(self, data, subspace, fitter, labels, transforms, bone_count, k, screen_rank):
        d = data.device
        self.data, self.subspace, self.fitter = data, subspace, fitter
        self.transforms = transforms
        self.bone_count = bone_count
        self.step = WeightStep(data, subspace, bone_count, k, extra_candidates=4, screen_rank=screen_rank)
        self.step.start_from_labels(labels)
        self.gram_q = wp.empty((bone_count, bone_count), dtype=wp.mat44d, device=d)
        self.alive_host = np.ones(bone_count, np.int32)
        self.alive = wp.array(self.alive_host, dtype=wp.int32, device=d)
        self.parents = np.full(bone_count, -1, np.int32)
        self.joint_pos = np.zeros((bone_count, 3))
        self.centroids = np.zeros((bone_count, 3))
        self.mass = np.ones(bone_count)

    @property
    def indices(self) -> wp.array:
        return self.step.indices

    @property
    def weights(self) -> wp.array:
        return self.step.weights

    def set_smoothness(self, smoothness: float) -> None:
        data = self.data
        rest = data.rest.numpy()
        # The data term of one vertex is ~ T * |v - centroid|^2 (normalised units):
        # omega is relative to that, so the same value means the same at any size.
        spread = float(np.mean(np.sum((rest - rest.mean(axis=0)) ** 2, axis=1)))
        strength = smoothness * data.frame_count * spread
        # A length change below 1e-3 of the diagonal counts as rigid.
        rigidness_weights(data.frames, data.rest, data.adj_offsets, data.adj, strength, 1e-3,
                          out=self.step.neighbour_weights)  # fmt: skip

    def update_weights(self) -> float:
        """The weight step over the live bones (candidates re-screened every round)."""
        return self.step.solve(self.transforms, screen=True, alive=self.alive)

    def prune(self, fraction: float | None) -> None:
        """Moments of the current weights; bones with too little influence die (not with None)."""
        self.fitter.moments(self.indices, self.weights, self.bone_count)
        pair = self.fitter.pair_mom.numpy()
        self.pair = pair
        mass = np.einsum("jj->j", pair[:, :, 3, 3]).copy()
        self.mass = mass
        alive = self.alive_host > 0
        if fraction is not None:
            alive &= mass > fraction * mass.max()
        self.centroids = pair[np.arange(self.bone_count), np.arange(self.bone_count), :3, 3] / np.maximum(mass, 1e-300)[:, None]
        if not np.array_equal(alive.astype(np.int32), self.alive_host):
            self.alive_host = alive.astype(np.int32)
            self.alive.assign(self.alive_host)

    def topology(self, joint_prior: float) -> np.ndarray:
        """Minimum spanning tree on the joint cost; returns the parent array."""
        transform_gram(self.transforms, out=self.gram_q)
        q = self.gram_q.numpy()
        alive = np.flatnonzero(self.alive_host)
        t_count = self.data.frame_count
        shared = self.pair[:, :, 3, 3]
        # The prior of a joint: where the two bones' vertices meet (the centroid of
        # the vertices they share), else halfway between their centroids.
        shared_mass = np.maximum(shared, 1e-300)[..., None]
        prior = np.where(
            (shared > 1e-12 * shared.max())[..., None],
            self.pair[..., :3, 3] / shared_mass,
            0.5 * (self.centroids[:, None] + self.centroids[None, :]),
        )
        positions, motion = joint_solve(q, prior, joint_prior * t_count)
        cost = np.full_like(motion, np.inf)
        share = shared > 1e-12 * shared.max()
        cost[share] = motion[share] / shared[share]
        # Bones that share no vertex may still be joined (separate mesh parts), but
        # only when nothing else connects their parts: a huge, finite cost.
        fallback = ~share & np.isfinite(motion)
        cost[fallback] = 1e12 * (1.0 + motion[fallback])
        parents = np.full(self.bone_count, -1, np.int32)
        sub_parents, root = spanning_tree(cost[np.ix_(alive, alive)], self.mass[alive])
        parents[alive] = np.where(sub_parents >= 0, alive[np.maximum(sub_parents, 0)], -1)
        self.parents = parents
        self.root = int(alive[root])
        child = np.flatnonzero(parents >= 0)
        self.joint_pos = self.centroids.copy()
        self.joint_pos[child] = positions[child, parents[child]]
        return parents

    def merge_rigid(self, max_angle: float, tolerance: float, total_sq: float, limit: int) -> int:
        """Merge child bones that move rigidly with their parent into the parent.

        A real joint articulates; a child whose motion relative to its parent
        is nearly constant is a redundant split of one rigid part. Following
        the parent rigidly would cost the child's vertices
        ``sum_t tr((X_t - C) P_kk (X_t - C)^T)`` (``X_t = M_tj^-1 M_tk``, C their
        mean); as an RMS angle (that cost over mass * T * r^2, r the vertices'
        RMS distance from the joint) it is the joint's articulation. A child
        merges when its joint articulates less than ``max_angle`` (radians:
        a redundant split, whatever the fit) or when the cost is below
        ``tolerance * total_sq`` (the current squared error: cheap next to what
        is already lost); cheapest first, at most ``limit`` a round.
        Returns how many merged.
        """
        parents = self.parents
        child = np.flatnonzero((parents >= 0) & (self.alive_host > 0))
        if child.size == 0 or (max_angle <= 0 and tolerance <= 0):
            return 0
        m = self.transforms.numpy()
        mj, mk = m[:, parents[child]], m[:, child]
        rot = np.einsum("tkba,tkbc->tkac", mj[..., :3, :3], mk[..., :3, :3])  # R_j^T R_k
        shift = np.einsum("tkba,tkb->tka", mj[..., :3, :3], mk[..., :3, 3] - mj[..., :3, 3])
        u, _, vt = np.linalg.svd(rot.sum(axis=0))
        mean_rot = u @ vt
        flip = np.linalg.det(mean_rot) < 0
        u[flip, :, 2] *= -1.0
        mean_rot = u @ vt
        diff = np.concatenate([rot - mean_rot[None], (shift - shift.mean(axis=0))[..., None]], axis=-1)  # [T, K, 3, 4]
        pkk = self.pair[child, child]  # [K, 4, 4]
        cost = np.einsum("tkab,kbc,tkac->k", diff, pkk, diff)
        # Scale-free: the RMS angle (radians) the child's vertices would be off,
        # cost / (mass * T * r^2) with r the RMS distance of its vertices from its joint.
        mass = np.maximum(pkk[:, 3, 3], 1e-300)
        o = self.joint_pos[child]
        r2 = (np.einsum("kaa->k", pkk[:, :3, :3]) - 2.0 * np.einsum("ka,ka->k", o, pkk[:, :3, 3])) / mass
        r2 = np.maximum(r2 + np.einsum("ka,ka->k", o, o), 1e-12)
        angle = np.sqrt(cost / (mass * self.data.frame_count * r2))
        self.last_angles = (child, angle)
        ranked = np.argsort(cost, kind="stable")
        keep: list[int] = []
        for r in ranked:
            if len(keep) >= limit:
                break
            if angle[r] >= max_angle and cost[r] >= tolerance * total_sq:
                continue
            j = int(child[r])
            # Never merge into a bone that merges itself this round (chains go one link a round).
            if parents[j] in keep or any(parents[x] == j for x in keep):
                continue
            keep.append(j)
        if not keep:
            return 0
        rigid = np.array(keep, dtype=np.int64)
        target = np.arange(self.bone_count)
        target[rigid] = parents[rigid]
        indices = target[self.indices.numpy()]
        weights = self.weights.numpy()
        k = indices.shape[1]
        for a in range(k):
            for b in range(a + 1, k):
                same = (indices[:, a] == indices[:, b]) & (weights[:, b] > 0)
                weights[same, a] += weights[same, b]
                weights[same, b] = 0.0
        self.indices.assign(indices.astype(np.int32))
        self.weights.assign(weights)
        self.alive_host[rigid] = 0
        self.alive.assign(self.alive_host)
        return int(rigid.size)

    def update_transforms(self, joint_weight: float, sweeps: int, fixed_lengths: bool = False) -> None:
        alive = np.flatnonzero(self.alive_host)
        # lambda in vertices' worth: the average bone's mass (sum of w^2) times joint_weight.
        lam = joint_weight * float(self.mass[alive].mean())
        joints = JointConstraints.from_edges(
            self.bone_count, self.parents, self.joint_pos, np.full(self.bone_count, lam), self.data.device,
            fixed_lengths=fixed_lengths,
        )  # fmt: skip
        self.fitter.update(self.transforms, sweeps, joints)

    def place_held_joints(self) -> None:
        """Move each held joint to the pivot its own bone's vertices fit best.

        With the joint held, child k's translation is ``T_tk = (R_tp - R_tk) o + T_tp``,
        linear in the joint ``o``; its vertices' error is
        ``s_k |T_tk - T*_tk|^2`` + const, ``T*_tk`` the free best translation for the
        current rotation (from the moments). So ``o`` solves a 3x3 least squares over
        the frames. Small dense algebra on the [T, B] moment tables (numpy).
        """
        frame = self.fitter.frame_mom.numpy()  # [T, B, 4, 4]: sum_i w_ij v'_ti [v_i; 1]^T
        pair = self.pair  # [B, B, 4, 4]
        m = self.transforms.numpy()
        # The cross moment of each bone with the others' motion taken out: X_tk = Y_tk - sum_n M_tn P_nk.
        others = np.einsum("tnab,nkbc->tkac", m, pair) - np.einsum("tkab,kkbc->tkac", m, pair)
        x = frame - others
        for k in np.flatnonzero((self.parents >= 0) & (self.alive_host > 0)):
            p = self.parents[k]
            s = pair[k, k, 3, 3]
            if s <= 1e-12:
                continue
            rk, rp, tp = m[:, k, :3, :3], m[:, p, :3, :3], m[:, p, :3, 3]
            best = x[:, k, :3, 3] / s - rk @ (pair[k, k, :3, 3] / s)  # T*_tk
            a = rp - rk
            lhs = np.einsum("tba,tbc->ac", a, a)
            rhs = np.einsum("tba,tb->a", a, best - tp)
            values, vectors = np.linalg.eigh(lhs)
            keep = values > 1e-9 * max(values[-1], 1e-300)
            # Directions the motion does not pin down (a hinge's axis) keep the current joint.
            current = self.joint_pos[k]
            coords = vectors.T @ (rhs - lhs @ current)
            step = np.where(keep, coords / np.where(keep, values, 1.0), 0.0)
            self.joint_pos[k] = current + vectors @ step

    def hold_joints(self) -> None:
        """Put every child's joint exactly where its parent takes it, parents first.

        The Gauss-Seidel pass holds each child at its parent's transform of the
        moment, which a later parent update moves; one pass down the tree makes
        the constraint exact (only translations change: ``T_k = M_p o_k - R_k o_k``).
        """
        m = self.transforms.numpy()
        oh = np.concatenate([self.joint_pos, np.ones((self.bone_count, 1))], axis=1)
        for k in tree_order(self.parents, self.alive_host):
            p = self.parents[k]
            if p >= 0:
                m[:, k, :3, 3] = (m[:, p] @ oh[k])[:, :3] - m[:, k, :3, :3] @ self.joint_pos[k]
        self.transforms.assign(m)

    def finish(self, anim: MeshAnimation) -> dict:
        """Compact the live bones, order them parents first, and build the skeleton and skinning in world units."""
        data = self.data
        sq_sum, sq_max = skin_errors(data.frames, data.rest, self.indices, self.weights, self.transforms)
        order = tree_order(self.parents, self.alive_host)
        new_of = np.full(self.bone_count, -1, np.int32)
        new_of[order] = np.arange(order.size, dtype=np.int32)
        indices = self.indices.numpy()
        weights = self.weights.numpy()
        remapped = new_of[indices]
        if (remapped[weights > 0] < 0).any():
            raise AssertionError("a pruned bone still carries weight")
        indices = np.where(weights > 0, remapped, 0).astype(np.int32)
        transforms = to_world(self.transforms.numpy()[:, order], data.center, data.scale)
        parents = np.array([new_of[p] if p >= 0 else -1 for p in self.parents[order]], np.int32)
        joints_world = self.joint_pos[order] * data.scale + data.center
        bind = np.tile(np.eye(4), (order.size, 1, 1))
        bind[:, :3, 3] = joints_world
        width = max(2, len(str(order.size - 1)))
        names = [f"joint_{j:0{width}d}" for j in range(order.size)]
        skinning = Skinning(rest=anim.rest.copy(), indices=indices, weights=weights, transforms=transforms)
        return {"skinning": skinning, "skeleton": Skeleton(names, parents, bind), "errors": (sq_sum, sq_max)}
