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
4. transforms with the joint constraints (kernels/transforms.py), per frame;
5. weights with smoothness (kernels/weights.py + kernels/laplacian.py), per vertex;

until the tree and the error settle. Steps 2-3 are small dense algebra on
B x B tables (numpy); everything per vertex or per frame is a Warp kernel.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np
import warp as wp

from .animation import MeshAnimation
from .clustering import cluster_bones
from .device import init_warp
from .kernels import laplacian as kl
from .kernels import moments as km
from .kernels import skinning as ks
from .kernels import subspace as kss
from .kernels import weights as kw
from .kernels.transforms import JointConstraints
from .metrics import e_rms_from_sum, stats_from_sums
from .model import Decomposition, Skeleton, Skinning
from .report import SkeletonReport
from .problem import TransformFitter, build_subspace, check_problem, to_world, upload


def default_start_bones(vertex_count: int) -> int:
    """Over-complete start when no count is given: enough for a full body, never more than N/8."""
    return int(max(2, min(60, vertex_count // 8)))


def extract_skeleton(
    anim: MeshAnimation,
    bones: int | None = None,
    max_influences: int = 4,
    iterations: int = 40,
    tolerance: float = 1e-4,
    device: str = "cpu",
    seed: int = 0,
    *,
    smoothness: float = 0.01,
    joint_weight: float = 0.5,
    joint_prior: float = 1e-4,
    prune: float = 1e-2,
    merge_angle: float = 1.0,
    merge_tolerance: float = 0.05,
    transform_sweeps: int = 2,
    init_rounds: int = 10,
    screen_rank: int = 12,
    callback: Callable[[int, float], None] | None = None,
) -> Decomposition:
    """A joint hierarchy, its per-frame motion and smooth K-sparse weights from the animation alone.

    Args:
        anim: the animation (see :func:`warpskin.load_animation`).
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
            ``_RigState.merge_rigid``): a joint that does not move is a
            redundant split (0: never merge).
        merge_tolerance: also merge a bone when following its parent rigidly
            would cost its vertices less than this fraction of the current
            squared error (0: never).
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
    anim.validate()
    n = anim.vertex_count
    b0 = int(bones) if bones is not None else default_start_bones(n)
    check_problem(anim, b0, max_influences)
    k = int(min(max_influences, b0))
    dev = init_warp(device)
    with wp.ScopedDevice(dev):
        data = upload(anim, dev)
        subspace = build_subspace(data, keep=screen_rank)
        fitter = TransformFitter(data, b0)
        labels, transforms = cluster_bones(
            data, b0, seed=seed, rounds=init_rounds, fitter=fitter, subspace=subspace, screen_rank=screen_rank
        )
        state = _RigState(data, subspace, fitter, labels, transforms, b0, k, screen_rank)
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
        # The weights were solved last: fit the motion (and joints) to them once more.
        state.prune(None)
        state.topology(joint_prior)
        state.update_transforms(joint_weight, transform_sweeps)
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
        smoothness=smoothness, joint_weight=joint_weight, seconds=time.perf_counter() - start,
    )  # fmt: skip
    return Decomposition(anim, skinning, skeleton, report)


def bone_length_change(skinning: Skinning, skeleton: Skeleton, diagonal: float) -> float:
    """Largest change over the animation of a parent-child joint distance, / ``diagonal``."""
    parents = np.asarray(skeleton.parents)
    child = np.flatnonzero(parents >= 0)
    if child.size == 0:
        return 0.0
    rest = skeleton.bind_transforms[:, :3, 3]
    world = np.einsum("tbij,bj->tbi", skinning.transforms[:, :, :3, :], np.c_[rest, np.ones(len(rest))])
    length = np.linalg.norm(world[:, child] - world[:, parents[child]], axis=2)
    rest_length = np.linalg.norm(rest[child] - rest[parents[child]], axis=1)
    return float(np.abs(length - rest_length[None]).max() / max(diagonal, 1e-30))


class _RigState:
    """Device buffers and the current tree of the extraction loop."""

    def __init__(self, data, subspace, fitter, labels, transforms, bone_count, k, screen_rank):
        d = data.device
        n = data.vertex_count
        self.data, self.subspace, self.fitter = data, subspace, fitter
        self.transforms = transforms
        self.bone_count = bone_count
        self.screen_rank = screen_rank
        idx0 = np.zeros((n, k), np.int32)
        idx0[:, 0] = labels.numpy()
        w0 = np.zeros((n, k))
        w0[:, 0] = 1.0
        self.indices = wp.array(idx0, dtype=wp.int32, device=d)
        self.weights = wp.array(w0, dtype=wp.float64, device=d)
        self.new_indices = wp.empty_like(self.indices)
        self.new_weights = wp.empty_like(self.weights)
        self.errors = wp.zeros(n, dtype=wp.float64, device=d)
        self.total = wp.zeros(1, dtype=wp.float64, device=d)
        self.extra = wp.full((n, 4), -1, dtype=wp.int32, device=d)
        self.gram_q = wp.empty((bone_count, bone_count), dtype=wp.mat44d, device=d)
        self.basis = wp.empty((bone_count, subspace.rank), dtype=wp.vec4, device=d)
        self.alive_host = np.ones(bone_count, np.int32)
        self.alive = wp.array(self.alive_host, dtype=wp.int32, device=d)
        self.adj_weights = wp.zeros(max(data.adj.shape[0], 1), dtype=wp.float64, device=d)
        self.parents = np.full(bone_count, -1, np.int32)
        self.joint_pos = np.zeros((bone_count, 3))
        self.centroids = np.zeros((bone_count, 3))
        self.mass = np.ones(bone_count)

    def set_smoothness(self, smoothness: float) -> None:
        data = self.data
        rest = data.rest.numpy()
        # The data term of one vertex is ~ T * |v - centroid|^2 (normalised units):
        # omega is relative to that, so the same value means the same at any size.
        spread = float(np.mean(np.sum((rest - rest.mean(axis=0)) ** 2, axis=1)))
        strength = smoothness * data.frame_count * spread
        # A length change below 1e-3 of the diagonal counts as rigid.
        kl.rigidness_weights(data.frames, data.rest, data.adj_offsets, data.adj, strength, 1e-3, out=self.adj_weights)

    def update_weights(self) -> float:
        data, sub = self.data, self.subspace
        b = self.bone_count
        km.transform_gram(self.transforms, out=self.gram_q)
        kss.bone_basis(sub.basis, self.transforms, b, out=self.basis)
        kss.screen_bones(sub.coeffs, data.rest, self.basis, self.gram_q, b, self.extra, rank=self.screen_rank, alive=self.alive)
        kw.solve_weights(
            data.frames, data.rest, self.transforms, self.gram_q, sub.coeffs, self.basis, data.traj_sq,
            data.adj_offsets, data.adj, self.extra, self.indices, self.weights, self.adj_weights,
            self.new_indices, self.new_weights, self.errors, rank=self.screen_rank, alive=self.alive,
        )
        self.indices, self.new_indices = self.new_indices, self.indices
        self.weights, self.new_weights = self.new_weights, self.weights
        wp.utils.array_sum(self.errors, out=self.total)
        return float(self.total.numpy()[0])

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
        km.transform_gram(self.transforms, out=self.gram_q)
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

    def update_transforms(self, joint_weight: float, sweeps: int) -> None:
        alive = np.flatnonzero(self.alive_host)
        # lambda in vertices' worth: the average bone's mass (sum of w^2) times joint_weight.
        lam = joint_weight * float(self.mass[alive].mean())
        joints = JointConstraints.from_edges(
            self.bone_count, self.parents, self.joint_pos, np.full(self.bone_count, lam), self.data.device
        )
        self.fitter.update(self.transforms, sweeps, joints)

    def finish(self, anim: MeshAnimation) -> dict:
        """Compact the live bones, order them parents first, and build the rig in world units."""
        data = self.data
        sq_sum, sq_max = ks.skin_errors(data.frames, data.rest, self.indices, self.weights, self.transforms)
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


def joint_solve(q: np.ndarray, prior: np.ndarray, mu: float) -> tuple[np.ndarray, np.ndarray]:
    """Regularised joint position of every bone pair and its motion cost.

    With ``G = Q_jj - Q_jk - Q_kj + Q_kk`` (so ``[o; 1]^T G [o; 1] =
    sum_t |(M_tj - M_tk)[o; 1]|^2``), the joint solves
    ``(G_3x3 + mu I) o = -G_3,4 + mu p_jk`` (Anguelov et al. use the bones'
    mean centroid as ``p_jk``; it only matters where the motion leaves the
    joint undetermined, e.g. along a hinge's axis), solved on the directions
    the motion determines, with ``p_jk`` along the others.

    Args:
        q: transform Gram [B, B, 4, 4] (point rows only).
        prior: where each pair's joint should be absent other evidence [B, B, 3].
        mu: regularisation weight.

    Returns:
        (positions [B, B, 3], motion cost [B, B] = [o; 1]^T G [o; 1]).
    """
    diag = np.einsum("jjab->jab", q)
    g = diag[:, None] + diag[None, :] - q - np.swapaxes(q, 0, 1)
    # Directions the motion does not pin down (a hinge's axis, a pair that barely
    # moves) take the prior; the others the least-squares answer. Truncating the
    # small eigenvalues (below 1% of the largest) keeps a near-hinge joint from
    # sliding far along its axis, which a small mu alone does not.
    a = g[..., :3, :3]
    values, vectors = np.linalg.eigh(a)
    keep = values > np.maximum(1e-2 * values[..., -1:], 1e-300)
    residual = -g[..., :3, 3] - np.einsum("jkab,jkb->jka", a, prior)
    coords = np.einsum("jkai,jka->jki", vectors, residual)
    step = np.where(keep, coords / np.where(keep, values + mu, 1.0), 0.0)
    o = prior + np.einsum("jkai,jki->jka", vectors, step)
    oh = np.concatenate([o, np.ones(o.shape[:2] + (1,))], axis=-1)
    motion = np.einsum("jka,jkab,jkb->jk", oh, g, oh)
    np.fill_diagonal(motion, np.inf)
    return o, np.maximum(motion, 0.0)


def spanning_tree(cost: np.ndarray, mass: np.ndarray) -> tuple[np.ndarray, int]:
    """Minimum spanning tree (Prim) of a complete graph, rooted at its centre.

    Args:
        cost: symmetric [B, B] edge costs (inf: no edge).
        mass: [B] bone influence, breaks ties between centres.

    Returns:
        (parents [B] with -1 at the root, root index).
    """
    b = cost.shape[0]
    if b == 1:
        return np.array([-1], np.int32), 0
    in_tree = np.zeros(b, bool)
    in_tree[0] = True
    best = cost[0].copy()
    link = np.zeros(b, np.int64)
    edges = []
    for _ in range(b - 1):
        candidates = np.where(in_tree, np.inf, best)
        v = int(np.argmin(candidates))
        if not np.isfinite(candidates[v]):
            # Disconnected (no finite cost at all): hang the rest on the heaviest bone.
            v = int(np.flatnonzero(~in_tree)[0])
            link[v] = int(np.argmax(np.where(in_tree, mass, -np.inf)))
        edges.append((int(link[v]), v))
        in_tree[v] = True
        closer = cost[v] < best
        best = np.where(closer, cost[v], best)
        link = np.where(closer, v, link)
    neighbours = [[] for _ in range(b)]
    for a, c in edges:
        neighbours[a].append(c)
        neighbours[c].append(a)
    root = _tree_centre(neighbours, mass)
    parents = np.full(b, -1, np.int32)
    stack, seen = [root], {root}
    while stack:
        u = stack.pop()
        for w in neighbours[u]:
            if w not in seen:
                seen.add(w)
                parents[w] = u
                stack.append(w)
    return parents, root


def _tree_centre(neighbours: list[list[int]], mass: np.ndarray) -> int:
    """The node of smallest eccentricity (hops); the heaviest among equals."""
    b = len(neighbours)

    def farthest(src: int) -> np.ndarray:
        dist = np.full(b, -1)
        dist[src] = 0
        frontier = [src]
        while frontier:
            nxt = []
            for u in frontier:
                for w in neighbours[u]:
                    if dist[w] < 0:
                        dist[w] = dist[u] + 1
                        nxt.append(w)
            frontier = nxt
        return dist

    ecc = np.array([farthest(s).max() for s in range(b)])
    centres = np.flatnonzero(ecc == ecc.min())
    return int(centres[np.argmax(mass[centres])])


def tree_order(parents: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """Live bones in breadth-first order from the roots (parents before children)."""
    parents = np.asarray(parents)
    live = np.flatnonzero(np.asarray(alive) > 0)
    order = [int(j) for j in live if parents[j] < 0]
    head = 0
    while head < len(order):
        u = order[head]
        head += 1
        order += [int(j) for j in live if parents[j] == u]
    return np.array(order, np.int64)
