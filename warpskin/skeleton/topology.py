"""The skeleton's topology and joints: small dense algebra on B x B tables (numpy).

* :func:`joint_solve` - every bone pair's regularised joint position and its
  motion cost (Anguelov et al. 2004);
* :func:`spanning_tree` - the minimum spanning tree of the joint costs, rooted
  at its centre; :func:`tree_order` - parents before children;
* :func:`bone_length_change` - how far a skeleton's bones stretch over the animation.
"""

from __future__ import annotations

import numpy as np

from ..model import Skeleton, Skinning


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
