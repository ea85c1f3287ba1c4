"""Clustering initialisation: every vertex on exactly one of B bones.

Orchestration only; the kernels are in ``kernels_clustering.py`` and
``kernels_subspace.py``.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ..errors import SolveError
from ..kernels.segments import build_segments
from ..problem import DeviceAnimation
from . import kernels_clustering as kc
from . import kernels_moments as km
from . import kernels_subspace as kss
from .steps import TransformFitter, identity_transforms
from .subspace import Subspace, build_subspace


def cluster_bones(
    data: DeviceAnimation,
    bone_count: int,
    seed: int = 0,
    rounds: int = 10,
    fitter: TransformFitter | None = None,
    subspace: Subspace | None = None,
    screen_rank: int = 12,
    subspace_fits: bool = False,
    split: str = "far",
):
    """Clustering initialisation: every vertex on one of exactly ``bone_count`` bones.

    The first clustering of :func:`cluster_states` (no merge-split moves); see there.

    Returns:
        (labels [N] int32 on the device, transforms [T, bone_count] mat44d).
    """
    return cluster_states(data, bone_count, seed, rounds, fitter, subspace, screen_rank, subspace_fits, split)[0]


def cluster_states(
    data: DeviceAnimation,
    bone_count: int,
    seed: int = 0,
    rounds: int = 10,
    fitter: TransformFitter | None = None,
    subspace: Subspace | None = None,
    screen_rank: int = 12,
    subspace_fits: bool = False,
    split: str = "far",
    merges: int = 0,
    merge_fraction: float = 0.5,
    graphs: bool | None = None,
    moves: bool | None = None,
):
    """Clusterings with every vertex on one of exactly ``bone_count`` bones.

    Starts from one cluster; at each level splits the clusters that explain
    their vertices worst (seeds: two far-apart vertices in trajectory space,
    the first chosen with a ``seed``-dependent jitter), then runs ``rounds``
    k-means rounds (fit each cluster's rigid motion per frame by Kabsch, move
    every vertex to the bone that predicts its trajectory best, ranked in the
    trajectory subspace). Empty clusters are dropped and re-split, never left
    to produce NaNs. ``screen_rank`` leading subspace directions rank the bones
    (a coarse ranking is enough to assign clusters, and it is the costly step).
    ``subspace_fits`` also fits the clusters' motions to the subspace-projected
    frames (O(N r) per fit instead of O(N T): for long sequences).
    ``split`` picks how a cluster is split: ``"far"`` as above (:func:`split_far`),
    ``"rest"`` in the rest pose around its worst vertex (:func:`split_rest`),
    ``"patch"`` by the motions of rest-pose patches around the far pair
    (:func:`split_far` with ``patches``).

    Then up to ``merges`` merge-split moves: the cluster whose vertices lose
    least by moving to their next-best bones is emptied and the worst cluster
    split in its place (with ``rounds`` k-means rounds), while that loss is below
    ``merge_fraction`` of the worst cluster's error. Hierarchical splitting
    leaves such clusters where two motions were cut apart early (a part split in
    two that moves as one, tiny clusters beside a big one); few poses make them
    common.

    ``graphs``: a level's k-means rounds after its first are one captured graph,
    replayed (default: on CUDA with its memory pool; never with ``subspace_fits``).
    The same clusterings bit for bit; on a small mesh a round is a dozen short kernels
    whose launches cost more than they run.

    ``moves``: an eager k-means round after a level's first updates the moments by the
    vertices that moved (:meth:`TransformFitter.move_vertices`) rather than summing
    them afresh (default: on the CPU). The same sums to round-off: the horse's and samba's
    clusterings took 30-40% less time, their solves ending at the same E_RMS to 12 digits.

    Returns:
        The clustering reached before any move, then after each move: a list of
        (labels [N] int32 on the device, transforms [T, bone_count] mat44d).
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    d = data.device
    n = data.vertex_count
    fitter = fitter or TransformFitter(data, bone_count)
    subspace = subspace or build_subspace(data)
    labels = wp.zeros(n, dtype=wp.int32, device=d)
    spare = wp.zeros(n, dtype=wp.int32, device=d)
    ones = wp.array(np.ones((n, 1)), dtype=wp.float64, device=d)
    errors = wp.zeros(n, dtype=wp.float64, device=d)
    scratch = [wp.zeros(n, dtype=wp.float64, device=d) for _ in range(3)]
    transforms = identity_transforms(data.frame_count, bone_count, d)
    gram_q = wp.empty((bone_count, bone_count), dtype=wp.mat44d, device=d)
    basis = wp.empty((bone_count, subspace.rank), dtype=wp.vec4, device=d)
    unsplittable: set[int] = set()

    def fit(nb: int) -> None:
        fitter.fit(labels.reshape((n, 1)), ones, nb, transforms, sweeps=1, subspace=subspace if subspace_fits else None)

    def reassign(nb: int) -> None:
        # New labels into `spare`, approximate fit errors into `errors`.
        km.transform_gram(transforms, nb, out=gram_q, diagonal=True)  # reassign reads Q[b, b] only
        kss.bone_basis(subspace.basis, transforms, nb, out=basis)
        kss.reassign(
            subspace.coeffs, data.rest, basis, gram_q, nb, labels, data.traj_sq, spare, errors, rank=screen_rank
        )

    if graphs is None:
        # Not on the CPU: a CPU capture records the calling thread's launches only, so its replays
        # run on one thread. On 2 cores that won 0.02-0.04 s of the horse's clustering in some
        # hours and lost 0.1-0.15 s of samba's in others (20000 x 100 frames: 0.52 -> 0.70 s).
        graphs = d.is_cuda and wp.is_mempool_enabled(d)
    graphs = bool(graphs) and not subspace_fits  # (the subspace fit allocates its tables each call)
    moves = (d.is_cpu if moves is None else bool(moves)) and not subspace_fits

    def kmeans(nb: int) -> None:
        # `rounds` of fit + reassign. Eagerly the label buffers swap; as a graph the new labels
        # are copied back instead (a graph holds the addresses it was captured with). The
        # first round runs eagerly: it allocates this bone count's tables and sizes the scratch.
        nonlocal labels, spare
        if not graphs or rounds < 3:
            for r in range(rounds):
                # After the first round the moments follow the vertices that moved (a few
                # percent a round): on the CPU, where the labels are host memory.
                if r > 0 and moves and fitter.move_vertices(spare.numpy(), labels.numpy(), nb):
                    fitter.update(transforms, sweeps=1)
                else:
                    fit(nb)
                reassign(nb)
                labels, spare = spare, labels
            return

        def body() -> None:
            fit(nb)
            reassign(nb)
            wp.copy(labels, spare)

        body()
        with wp.ScopedCapture(device=d, force_module_load=False) as capture:
            body()
        for _ in range(rounds - 1):
            wp.capture_launch(capture.graph)

    alternative = wp.zeros(n, dtype=wp.int32, device=d)
    states: list = []
    merged = 0
    nb = 1
    drops = 0
    fit(nb)
    reassign(nb)
    for _level in range(4 * bone_count + 16):
        segments = build_segments(labels.reshape((n, 1)), ones, nb)
        counts = np.diff(segments.offsets.numpy())
        if nb == bone_count and (counts > 0).all():
            states.append((wp.clone(labels), wp.clone(transforms)))
            if merged >= merges or nb < 3:
                return states
            merged += 1
            # Merge-split: empty the bone whose vertices lose least by going to their
            # next-best bones; the empty-cluster path below drops it and splits the worst.
            km.transform_gram(transforms, nb, out=gram_q, diagonal=True)
            kss.bone_basis(subspace.basis, transforms, nb, out=basis)
            kss.removal_costs(subspace.coeffs, data.rest, basis, gram_q, nb, labels, scratch[0], alternative,
                              rank=screen_rank)  # fmt: skip
            loss = wp.zeros(nb, dtype=wp.float64, device=d)
            kc.segment_sum(scratch[0], segments.order, segments.offsets, loss)
            cluster_err = wp.zeros(nb, dtype=wp.float64, device=d)
            kc.segment_sum(errors, segments.order, segments.offsets, cluster_err)
            loss_host, err_host = loss.numpy(), cluster_err.numpy()
            gone, worst = int(np.argmin(loss_host)), int(np.argmax(err_host))
            if gone == worst or loss_host[gone] >= merge_fraction * err_host[worst]:
                return states
            lab = labels.numpy()
            moving = lab == gone
            lab[moving] = alternative.numpy()[moving]
            labels.assign(lab)
            continue
        if (counts == 0).any() and drops < 3 + merged:
            # Drop empty clusters; their slots are refilled by the next splits.
            drops += 1
            keep = np.flatnonzero(counts > 0)
            mapping = np.full(nb, -1, np.int32)
            mapping[keep] = np.arange(keep.size, dtype=np.int32)
            kc.relabel(labels, wp.array(mapping, dtype=wp.int32, device=d))
            full = transforms.numpy()
            full[:, : keep.size] = full[:, keep]
            transforms.assign(full)
            unsplittable = {int(mapping[c]) for c in unsplittable if mapping[c] >= 0}
            nb = int(keep.size)
            continue
        if (counts == 0).any():
            # Splits keep emptying (near the vertex count, or in a sea of near-identical
            # motions): re-seed each empty cluster with the worst-explained vertex of a
            # cluster that can spare one, so the count never goes back again.
            lab = labels.numpy()
            donors = np.argsort(-errors.numpy(), kind="stable")
            sizes = counts.copy()
            head = 0
            for c in np.flatnonzero(counts == 0):
                while head < donors.size and sizes[lab[donors[head]]] < 2:
                    head += 1
                if head == donors.size:
                    if states:  # a merge-split move that cannot be completed: keep what was reached
                        return states
                    raise SolveError(f"cannot make {bone_count} distinct bones from {n} vertices")
                i = donors[head]
                head += 1
                sizes[lab[i]] -= 1
                sizes[c] = 1
                lab[i] = c
            labels.assign(lab)
            fit(nb)
            continue
        cluster_err = wp.zeros(nb, dtype=wp.float64, device=d)
        kc.segment_sum(errors, segments.order, segments.offsets, cluster_err)
        err_host = cluster_err.numpy()
        order = [int(c) for c in np.argsort(-err_host, kind="stable") if counts[c] >= 2 and int(c) not in unsplittable]
        chosen = order[: min(nb, bone_count - nb)]
        if not chosen:
            if states:
                return states
            raise SolveError(
                f"cannot make {bone_count} distinct bones: only {nb} groups of vertices move differently"
            )
        active = np.zeros(nb, np.int32)
        active[chosen] = 1
        active_d = wp.array(active, dtype=wp.int32, device=d)
        seeds = wp.zeros(nb, dtype=wp.int32, device=d)
        kc.jittered(errors, seed + 7919 * nb, scratch[0])
        kc.segment_argmax(scratch[0], segments.order, segments.offsets, active_d, seeds)
        mask = None
        if split == "rest":
            made = split_rest(data, labels, segments, seeds, chosen, nb, transforms, unsplittable)
        else:
            made = split_far(data, subspace, labels, segments, seeds, active_d, chosen, nb, transforms, unsplittable,
                             scratch, patches=split == "patch")  # fmt: skip
            if split == "patch" and made:
                made, mask = made
        if made == 0:
            continue
        nb += made
        if mask is not None:
            fitter.fit(labels.reshape((n, 1)), mask, nb, transforms, sweeps=1,
                       subspace=subspace if subspace_fits else None)  # fmt: skip
            reassign(nb)
            labels, spare = spare, labels
        kmeans(nb)
        fit(nb)
    if states:
        return states
    raise SolveError(f"the clustering could not settle on {bone_count} distinct bones (reached {nb})")


def split_far(data, subspace, labels, segments, seeds, active, chosen, nb, transforms, unsplittable, scratch,
              patches: bool = False):
    """Split each chosen cluster between its two far-apart vertices in trajectory space; returns how many.

    The new clusters take labels ``nb, nb + 1, ...`` and start from their parent's motion.
    With ``patches``, returns (how many, fit weights [N, 1]): the next fit uses only the
    rest-pose patches around the two seeds of each split cluster.
    """
    d = data.device
    # Two passes of "farthest from" approximate the cluster's farthest pair.
    kss.seed_distance(subspace.coeffs, data.rest, labels, seeds, scratch[0])
    seed_a = wp.zeros(nb, dtype=wp.int32, device=d)
    kc.segment_argmax(scratch[0], segments.order, segments.offsets, active, seed_a)
    kss.seed_distance(subspace.coeffs, data.rest, labels, seed_a, scratch[1])
    seed_b = wp.zeros(nb, dtype=wp.int32, device=d)
    kc.segment_argmax(scratch[1], segments.order, segments.offsets, active, seed_b)
    kss.seed_distance(subspace.coeffs, data.rest, labels, seed_b, scratch[2])
    # The plan, the motions and the labels on the device, one read of the outcome: on CUDA
    # the host's copies of seeds, distances, motions and labels each waited on the device.
    outcome = kc.split_by_seeds(wp.array(np.asarray(chosen, np.int32), dtype=wp.int32, device=d), seed_a,
                                seed_b, scratch[1], scratch[2], nb, transforms, labels).numpy()  # fmt: skip
    unsplittable.update(c for m, c in enumerate(chosen) if outcome[1 + m])
    made = int(outcome[0])
    if not patches or made == 0:
        return made
    # Motion hypotheses: the rest-pose patches around the two seeds alone fit the
    # two motions (weight 0 for the rest of the cluster); the reassignment then
    # gives each motion every vertex it predicts best, in any cluster or part.
    new_label_of = {}  # each split cluster's new label, in the plan's order
    for m, c in enumerate(chosen):
        if not outcome[1 + m]:
            new_label_of[c] = nb + len(new_label_of)
    a_host, b_host, lab = seed_a.numpy(), seed_b.numpy(), labels.numpy()
    rest = data.rest.numpy()
    order, offsets = segments.order.numpy(), segments.offsets.numpy()
    mask = np.ones(rest.shape[0])
    for c, new_label in new_label_of.items():
        members = order[offsets[c] : offsets[c + 1]]
        m = max(min(members.size // 2, PATCH_MIN), members.size // PATCH_DIV)
        mask[members] = 0.0
        for seed, label in ((a_host[c], c), (b_host[c], new_label)):
            near = members[np.argpartition(((rest[members] - rest[seed]) ** 2).sum(axis=1), m - 1)[:m]]
            lab[near] = label
            mask[near] = 1.0
    labels.assign(lab)
    return made, wp.array(mask.reshape(-1, 1), dtype=wp.float64, device=d)


#: A patch (motion hypothesis) is the ``max(PATCH_MIN, size // PATCH_DIV)`` rest-pose nearest members of a seed.
PATCH_MIN, PATCH_DIV = 8, 8
#: Parts smaller than this fraction of the vertices (buttons, stray vertices) add no patch candidate.
PART_FRACTION = 0.05


def split_rest(data, labels, segments, seeds, chosen, nb, transforms, unsplittable) -> int:
    """Split each chosen cluster in the rest pose; returns how many.

    The vertices nearer (rest pose) the cluster's worst-explained vertex than its
    centroid start the new cluster: a piece of the mesh at the
    cluster's worst end, whatever the trajectories look like. The next fits and
    reassignments then give its motion to every vertex (near or far) it predicts best.
    """
    rest = data.rest.numpy()
    order, offsets = segments.order.numpy(), segments.offsets.numpy()
    seed_host = seeds.numpy()
    lab = labels.numpy()
    full = transforms.numpy()
    made = 0
    for c in chosen:
        members = order[offsets[c] : offsets[c + 1]]
        p = rest[members]
        to_seed = ((p - rest[seed_host[c]]) ** 2).sum(axis=1)
        to_centre = ((p - p.mean(axis=0)) ** 2).sum(axis=1)
        go = to_seed < to_centre
        if not go.any() or go.all():
            unsplittable.add(c)
            continue
        lab[members[go]] = nb + made
        full[:, nb + made] = full[:, c]
        made += 1
    if made:
        labels.assign(lab)
        transforms.assign(full)
    return made


#: The split rules the candidates of :func:`best_clustering` alternate between.
SPLITS = ("far", "rest", "patch")


def candidate_starts(seed: int, count: int, parts: bool = False) -> list[tuple[str, int]]:
    """The ``count`` (split, seed) pairs :func:`best_clustering` tries, the plain one first.

    Far-pair splits at ``seed``, rest-pose splits at ``seed``, far-pair splits at
    ``seed + 1``, then both rules for each following seed. The far-pair rule is the
    better start on most long sequences; the rest-pose rule on few poses (with a
    short trajectory, far-apart vertices in trajectory space are often just far
    apart on the mesh, and the motion cannot tell the parts apart yet) and where a
    far-pair split is unlucky; the seed's jitter matters at many bones.

    ``parts`` (a mesh of several sizeable disconnected parts) adds patch splits at
    ``seed`` second, beyond the ``count``: a trajectory holds its vertex's position,
    so parts far apart are far apart in trajectory space even where the same bones
    move them, and far-pair splits cut part from part first, never to recover
    (:func:`split_far` with ``patches``: motions from rest-pose patches, which
    reach every part they fit).
    """
    starts = [("far", seed), ("rest", seed)]
    k = 1
    while len(starts) < count:
        starts += [("far", seed + k), ("rest", seed + k)]
        k += 1
    starts = starts[: max(int(count), 1)]
    if parts:
        starts.insert(1, ("patch", seed))
    return starts


#: Inputs of at most this many frames are "few poses" (scanned or sculpted examples).
FEW_POSES = 15


def default_merges(frame_count: int, parts: bool) -> int:
    """Merge-split moves when none are asked for: 2 for few poses or a mesh of several parts, else 0.

    They pay where the trajectory subspace is tiny (horse at 9 frames, 30 bones: 0.5428 -> 0.4999;
    samba at 12: 1.4053 -> 1.3525) and on meshes of several parts (the two-mesh production stage:
    0.5931 -> 0.5519; ``benchmarks/merges.py``). On the shared one-piece sequences of 48 to 400 frames, with split/merge in
    the alternation, they were never kept or ended no better, at 0.2-1.2 s of clustering.
    """
    return 2 if frame_count <= FEW_POSES or parts else 0


def several_parts(data: DeviceAnimation) -> bool:
    """Whether the mesh has two or more disconnected parts of at least ``PART_FRACTION`` of its vertices."""
    n = data.vertex_count
    if n < 2 * PATCH_MIN or data.adj.shape[0] < 2:
        return False
    sizes = np.bincount(kc.mesh_parts(data.adj_offsets, data.adj, n, data.device).numpy(), minlength=n)
    return int((sizes >= max(PART_FRACTION * n, PATCH_MIN)).sum()) >= 2


def best_clustering(
    data: DeviceAnimation,
    bone_count: int,
    score,
    *,
    seed: int = 0,
    candidates: int = 1,
    merges: int | None = None,
    margin: float = 0.10,
    **options,
):
    """The clustering to start from: ``candidates`` runs (:func:`candidate_starts`) of
    :func:`cluster_states` with up to ``merges`` merge-split moves each, judged by
    ``score(labels, transforms)`` (lower is better: the first weight solve's error).

    The first run's first clustering (the plain far-pair one) is the incumbent;
    another replaces it only when it scores more than ``margin`` lower (a fraction
    of the squared error): the final fit does not follow the first solve's error
    that closely, and gains below about 10% there are as likely to end worse as
    better (on the benchmark sequences: 4% and 9% lower ended 5% and 2% worse,
    8% lower 1% better; the gains kept were 15-60% lower). Deterministic for a ``seed``.
    ``options`` go to :func:`cluster_states`. A run that cannot make ``bone_count``
    bones is skipped; the first such error is raised when none can.

    Returns:
        (labels [N] int32, transforms [T, bone_count] mat44d, index of the winning
        run in :func:`candidate_starts`, index of its clustering in that run).
    """
    best, failure = None, None
    parts = several_parts(data)
    merges = default_merges(data.frames.shape[0], parts) if merges is None else merges
    starts = candidate_starts(seed, candidates, parts=parts)
    for k, (split, s) in enumerate(starts):
        try:
            states = cluster_states(data, bone_count, seed=s, split=split, merges=merges, **options)
        except SolveError as error:
            failure = failure or error  # a rule can fail where another does not (near one bone per vertex)
            continue
        for m, (labels, transforms) in enumerate(states):
            if best is None and len(states) == 1 and len(starts) == 1:
                return labels, transforms, k, m  # nothing to compare
            value = float(score(labels, transforms))
            if best is None or value < (1.0 - margin) * best[0]:
                best = (value, labels, transforms, k, m)
    if best is None:
        raise failure
    return best[1:]
