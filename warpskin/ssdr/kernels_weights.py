"""Per-vertex skinning weights: a small constrained least-squares solve each.

Vertex i minimises ``|A_i w - b_i|^2`` (A_i's columns ``stack_t(M_tj ṽ_i)``,
b_i the vertex's trajectory) subject to ``w >= 0``, ``sum w = 1`` and at most
K nonzeros. The normal equations come without touching the frames twice:
``G_jk = ṽ_i^T Q_jk ṽ_i`` from the transform Gram ``Q``, and ``g_j = sum_t
(M_tj ṽ_i) . v'_ti`` in one pass over the vertex's frames.

Candidates are the bones the vertex and its mesh neighbours already use (plus
optional extra bones per vertex, e.g. the best single-bone fits); the solve
keeps the vertex's current bones and fills up with the best single-bone fits.
The constrained problem is solved exactly by an active-set method
(Lawson-Hanson with the affinity constraint carried by a Lagrange multiplier),
so the KKT conditions hold to round-off. One thread per vertex (on CUDA; on
the CPU a few consecutive vertices, see the kernel); neighbours'
old weights are read, new ones written elsewhere (Jacobi), so the result does
not depend on thread order.

A vertex's solve has three steps, each a function: pick its unknowns, one pass
over its frames for their right-hand sides, the exact solve. One kernel runs
all three: split into three kernels on the H100 (the frame pass two light
threads a vertex, apart from the solve's registers) they took 13.5 ms at
200k x 1000 x 100 against the one kernel's 12.7 ms (benchmarks/gpu/bounds.sh,
results/gpu_h100_s14/bounds_split_*.txt): the frame pass alone took 9.0 ms.
"""


import functools

import warp as wp

from ..kernels.binaries import OPTIONS
from ..kernels.common import simplex_funcs, simplex_qp_from_func, swap_search_func
from ..kernels.launch import launch
from .kernels_subspace import single_bone_errors
from .kernels_transforms import point_rows

wp.set_module_options(OPTIONS)


@functools.cache
def _weight_kernel(solve_size: int, cand_size: int, by_bone: bool, group: int):
    """The per-vertex kernel for at most ``solve_size`` unknowns and ``cand_size`` candidates.

    ``by_bone``: its pass over the frames takes the bones in bone order, a vertex a thread;
    otherwise in slot order, ``group`` consecutive vertices a thread (see the kernel).
    """
    S = solve_size
    C = cand_size
    G = 1 if by_bone else group
    simplex_qp, objective, vec_s, ivec_s, mat_s = simplex_funcs(S, "unique")
    swap_search = swap_search_func(S, "unique")
    simplex_qp_from = simplex_qp_from_func(S, "unique")
    vec_c = wp.types.vector(length=C, dtype=wp.float64)
    ivec_c = wp.types.vector(length=C, dtype=wp.int32)
    mat_h = wp.types.matrix(shape=(S, 4), dtype=wp.float64)  # h_a, a row per picked bone
    ivec_gs = wp.types.vector(length=G * S, dtype=wp.int32)  # a thread's vertices' picks, S a vertex
    ivec_g = wp.types.vector(length=G, dtype=wp.int32)
    mat_gh = wp.types.matrix(shape=(G * S, 4), dtype=wp.float64)  # their h_a, S rows a vertex

    @wp.func
    def present(cand: ivec_c, n: int, b: int, seen: wp.uint64) -> int:
        # Whether bone b is among the first n candidates: bones below 64 by their bit in
        # `seen`, the others by a scan. The callers append in place: a function that returned
        # the updated list copied its C entries twice a call (the horse's weight solve took 6%
        # less on the CPU without those copies).
        if b < 64:
            return int((seen >> wp.uint64(b)) & wp.uint64(1))
        for c in range(n):
            if cand[c] == b:
                return 1
        return 0

    @wp.func
    def mark(seen: wp.uint64, b: int) -> wp.uint64:
        if b < 64:
            return seen | (wp.uint64(1) << wp.uint64(b))
        return seen

    @wp.func
    def pick_bones(
        i: int,
        coeffs: wp.array2d(dtype=wp.float32),
        bone_basis: wp.array2d(dtype=wp.vec4),
        gram_q: wp.array2d(dtype=wp.mat44d),
        adj_offsets: wp.array(dtype=wp.int32),
        adj: wp.array(dtype=wp.int32),
        extra: wp.array2d(dtype=wp.int32),
        old_indices: wp.array2d(dtype=wp.int32),
        old_weights: wp.array2d(dtype=wp.float64),
        alive: wp.array(dtype=wp.int32),
        rank: int,
        vh: wp.vec4d,
    ):
        # The unknowns of vertex i: (bones, how many, how many of them are its own).
        k_count = old_indices.shape[1]
        cand = ivec_c()
        n_cand = int(0)
        n_own = int(0)
        seen = wp.uint64(0)
        # Gather candidates: own bones first (they always enter the solve), then
        # neighbours' bones, then the extra list; no duplicates, at most C.
        for s in range(k_count):
            b = old_indices[i, s]
            if old_weights[i, s] > wp.float64(0.0) and alive[b] != 0:
                if n_cand < C and present(cand, n_cand, b, seen) == 0:
                    cand[n_cand] = b
                    seen = mark(seen, b)
                    n_cand += 1
        n_own = n_cand
        for e in range(adj_offsets[i], adj_offsets[i + 1]):
            nb = adj[e]
            for s in range(k_count):
                b = old_indices[nb, s]
                if old_weights[nb, s] > wp.float64(0.0) and alive[b] != 0:
                    if n_cand < C and present(cand, n_cand, b, seen) == 0:
                        cand[n_cand] = b
                        seen = mark(seen, b)
                        n_cand += 1
        for s in range(extra.shape[1]):
            b = extra[i, s]
            if b >= 0:
                if alive[b] != 0:
                    if n_cand < C and present(cand, n_cand, b, seen) == 0:
                        cand[n_cand] = b
                        seen = mark(seen, b)
                        n_cand += 1

        # Own bones, then the best single-bone fits, ranked cheaply in the trajectory
        # subspace (the exact fit follows).
        single = vec_c()
        taken = ivec_c()
        last = n_cand - 1
        for c in range(n_own, n_cand, 4):
            e4 = single_bone_errors(coeffs, i, bone_basis, gram_q, cand[c], cand[wp.min(c + 1, last)],
                                    cand[wp.min(c + 2, last)], cand[wp.min(c + 3, last)], rank, vh)  # fmt: skip
            for d in range(4):
                if c + d < n_cand:
                    single[c + d] = e4[d]
        pick = ivec_s()
        n_pick = int(0)
        for c in range(n_own):
            if n_pick < S:
                pick[n_pick] = c
                taken[c] = 1
                n_pick += 1
        while n_pick < S and n_pick < n_cand:
            best = int(-1)
            for c in range(n_cand):
                if taken[c] == 0:
                    if best < 0 or single[c] < single[best]:
                        best = c
            taken[best] = 1
            pick[n_pick] = best
            n_pick += 1
        # All S slots hold a bone (unpicked ones repeat the first and are never read): the
        # frame pass then runs a loop of constant length, unrolled, its table in registers.
        bones = ivec_s()
        for a in range(S):
            bones[a] = cand[pick[a]] if a < n_pick else cand[pick[0]]
        return bones, n_pick, wp.min(n_own, n_pick)

    @wp.func
    def slot_ranks(bones: ivec_s):
        # Each slot's place when the slots are sorted by bone (ties by slot). Every index is a
        # constant once the loops unroll: the tables stay in registers.
        rank = ivec_s()
        for a in range(S):
            r = int(0)
            for c in range(S):
                if bones[c] < bones[a] or (bones[c] == bones[a] and c < a):
                    r += 1
            rank[a] = r
        return rank

    @wp.func
    def in_rank_order(bones: ivec_s, rank: ivec_s):
        # The bones sorted: entry r is the bone of the slot ranked r.
        order = ivec_s()
        for a in range(S):
            for r in range(S):
                if rank[a] == r:
                    order[r] = bones[a]
        return order

    @wp.func
    def solve_picked(
        i: int,
        h: mat_h,
        bones: ivec_s,
        n_pick: int,
        n_own: int,
        vh: wp.vec4d,
        gram_q: wp.array2d(dtype=wp.mat44d),
        traj_sq: wp.array(dtype=wp.float64),
        adj_offsets: wp.array(dtype=wp.int32),
        adj: wp.array(dtype=wp.int32),
        old_indices: wp.array2d(dtype=wp.int32),
        old_weights: wp.array2d(dtype=wp.float64),
        adj_weights: wp.array(dtype=wp.float64),
        alive: wp.array(dtype=wp.int32),
        ridge_rel: wp.float64,
        swaps: int,
        new_indices: wp.array2d(dtype=wp.int32),
        new_weights: wp.array2d(dtype=wp.float64),
        errors: wp.array(dtype=wp.float64),
        rest_rhs: wp.array(dtype=wp.vec3d),
    ):
        # The exact solve of vertex i on its picked bones, from h_a (see the frame pass).
        k_count = old_indices.shape[1]
        # Smoothness (optional): sum_k a_ik (w - w_k)^2 with a_ik = adj_weights (omega d_ik
        # already folded in) adds sum_k a_ik to G's diagonal and sum_k a_ik w_k to g.
        lap = wp.float64(0.0)
        for e in range(adj_offsets[i], adj_offsets[i + 1]):
            lap += adj_weights[e]
        g_pick = vec_s()
        for a in range(n_pick):
            g_pick[a] = wp.dot(h[a], vh)

        gram = mat_s()
        rhs = vec_s()
        allowed = ivec_s()
        own = ivec_s()
        tgt = vec_s()
        scale = wp.float64(0.0)
        for a in range(n_pick):
            ba = bones[a]
            allowed[a] = 1
            if a < n_own:
                own[a] = 1
            if lap > wp.float64(0.0):
                for e in range(adj_offsets[i], adj_offsets[i + 1]):
                    nb = adj[e]
                    for s in range(k_count):
                        if old_indices[nb, s] == ba:
                            tgt[a] = tgt[a] + adj_weights[e] * old_weights[nb, s]
            rhs[a] = g_pick[a] + tgt[a]
            # The lower triangle (all the Cholesky factorisations read), mirrored above.
            for c in range(a + 1):
                gram[a, c] = wp.dot(vh, gram_q[ba, bones[c]] * vh)
                gram[c, a] = gram[a, c]
            gram[a, a] = gram[a, a] + lap
            scale += gram[a, a]
        scale = scale / wp.float64(wp.max(n_pick, 1))
        ridge = ridge_rel * scale + wp.float64(1e-300)
        tol = wp.float64(1e-12) * scale

        # Start from the vertex's current weights (its own bones are the first unknowns).
        start = vec_s()
        start_sum = wp.float64(0.0)
        for s in range(k_count):
            b = old_indices[i, s]
            if old_weights[i, s] > wp.float64(0.0) and alive[b] != 0:
                for a in range(n_own):
                    if bones[a] == b:
                        start[a] = start[a] + old_weights[i, s]
                        start_sum += old_weights[i, s]
        if start_sum > wp.float64(0.0):
            start = start / start_sum
            w = simplex_qp_from(gram, rhs, allowed, start, ridge, tol)
        else:
            w = simplex_qp(gram, rhs, allowed, ridge, tol)
        nnz = int(0)
        for a in range(S):
            if w[a] > wp.float64(0.0):
                nnz += 1
        if nnz > k_count and k_count == 1:
            # One influence: the exact answer is the best single bone.
            best = int(0)
            for a in range(n_pick):
                if gram[a, a] - wp.float64(2.0) * rhs[a] < gram[best, best] - wp.float64(2.0) * rhs[best]:
                    best = a
            w = vec_s()
            w[best] = wp.float64(1.0)
        elif nnz > k_count:
            # Sparseness: keep the K bones contributing most, solve again on them.
            keep = ivec_s()
            useful = ivec_s()  # the bones the unconstrained optimum uses: where swaps come from
            for a in range(S):
                if w[a] > wp.float64(0.0):
                    useful[a] = 1
            for r in range(k_count):
                best = int(-1)
                best_val = wp.float64(0.0)
                for a in range(S):
                    if keep[a] == 0 and w[a] > wp.float64(0.0):
                        val = w[a] * w[a] * gram[a, a]
                        if best < 0 or val > best_val:
                            best = a
                            best_val = val
                keep[best] = 1
            kept = vec_s()
            kept_sum = wp.float64(0.0)
            for a in range(S):
                if keep[a] != 0:
                    kept[a] = w[a]
                    kept_sum += w[a]
            w = simplex_qp_from(gram, rhs, keep, kept / kept_sum, ridge, tol)
            # The truncation is a start: swap bones in and out while that lowers the error.
            if swaps > 0:
                w = swap_search(gram, rhs, keep, useful, w, ridge, tol, swaps, S)
            # Never end worse than the old support (unless that is the support reached: the
            # same convex problem, the same optimum).
            same = int(1)
            for a in range(S):
                if (w[a] > wp.float64(0.0)) != (own[a] != 0):
                    same = 0
            if n_own > 0 and same == 0:
                w_own = simplex_qp_from(gram, rhs, own, start, ridge, tol) if start_sum > wp.float64(0.0) else simplex_qp(gram, rhs, own, ridge, tol)
                if objective(gram, rhs, w_own) < objective(gram, rhs, w):
                    w = w_own

        # Write the K largest weights, largest first; renormalise against round-off.
        total = wp.float64(0.0)
        for a in range(S):
            total += w[a]
        used = ivec_s()
        rhs_i = wp.vec3d()
        for s in range(k_count):
            best = int(-1)
            for a in range(S):
                if used[a] == 0 and w[a] > wp.float64(0.0):
                    if best < 0 or w[a] > w[best]:
                        best = a
            if best >= 0:
                used[best] = 1
                new_indices[i, s] = bones[best]
                new_weights[i, s] = w[best] / total
                rhs_i += (w[best] / total) * wp.vec3d(h[best][0], h[best][1], h[best][2])
            else:
                new_indices[i, s] = bones[0]
                new_weights[i, s] = wp.float64(0.0)
        # The fit error alone, without the smoothness term.
        err = objective(gram, rhs, w) - lap * wp.dot(w, w) + wp.float64(2.0) * wp.dot(tgt, w) + traj_sq[i]
        errors[i] = wp.max(err, wp.float64(0.0))
        # sum_t A_t^T v'_t for the new weights (A_t = sum_s w_s R_t,s): all the rest fit
        # needs from the frames (kernels_correctives.fit_rest), left here by the same pass.
        rest_rhs[i] = rhs_i

    # A module per size, cached whatever else a process built. On CUDA at most 128 registers a
    # thread (as for two blocks of 256 an SM): the solve needs 255 and then ran 8 warps an SM,
    # stalled on memory; capped it spills more but runs twice the warps, 18% faster on the H100
    # at 200k x 1000 x 100 (benchmarks/gpu/bounds.sh; a third block gained nothing). Blocks of
    # 64 threads: a small mesh's few threads then reach every SM (the horse's 8431 filled 33 of
    # 132 in blocks of 256), 1.6 -> 1.0 ms a solve there and 12.7 -> 11.2 ms at 200k (32: the same).
    @wp.kernel(module="unique", module_options={**OPTIONS, "block_dim": 64}, launch_bounds=(256, 2))
    def solve_weights(
        offset: int,
        frames: wp.array2d(dtype=wp.vec3),
        rest: wp.array(dtype=wp.vec3d),
        transforms: wp.array2d(dtype=wp.mat44d),
        rows: wp.array3d(dtype=wp.vec4d),
        gram_q: wp.array2d(dtype=wp.mat44d),
        coeffs: wp.array2d(dtype=wp.float32),
        bone_basis: wp.array2d(dtype=wp.vec4),
        traj_sq: wp.array(dtype=wp.float64),
        adj_offsets: wp.array(dtype=wp.int32),
        adj: wp.array(dtype=wp.int32),
        extra: wp.array2d(dtype=wp.int32),
        old_indices: wp.array2d(dtype=wp.int32),
        old_weights: wp.array2d(dtype=wp.float64),
        adj_weights: wp.array(dtype=wp.float64),
        alive: wp.array(dtype=wp.int32),
        rank: int,
        ridge_rel: wp.float64,
        swaps: int,
        new_indices: wp.array2d(dtype=wp.int32),
        new_weights: wp.array2d(dtype=wp.float64),
        errors: wp.array(dtype=wp.float64),
        rest_rhs: wp.array(dtype=wp.vec3d),
    ):
        # g_a = sum_t (M_t,a ṽ) . v'_t for the picked bones: the one pass over frames.
        # g_a = h_a . ṽ with h_a = sum_t M_ta^T [v'_t; 0]: 12 FMAs a frame and bone into a
        # local [S, 4] table. Frames outside, bones inside: each frame is read once for all S
        # bones (S reads of the whole [T, N] array a solve otherwise). M^T [p; 0] is taken as
        # p_0 row_0 + p_1 row_1 + p_2 row_2: three 4-wide operations (one vector register
        # each on the CPU) instead of four dot products of scalars.
        if wp.static(by_bone):
            # One vertex a thread, its slots in bone order: neighbouring threads then mostly read
            # the same bone's transform at once (on CUDA a warp's load touches one line, not up
            # to 32, and the pass waits on those loads). Each row sums the same products in the
            # same order whatever its slot, so h is bit for bit the picked order's. From the
            # [T, B] table: the bone-major rows made the H100's 1M case 3% slower (a warp's
            # threads read one bone's rows at once either way; the rows cost more address
            # arithmetic). Not on the CPU, where the reordering cost 10%.
            i = wp.tid() + offset
            v = rest[i]
            vh = wp.vec4d(v[0], v[1], v[2], wp.float64(1.0))
            bones, n_pick, n_own = pick_bones(i, coeffs, bone_basis, gram_q, adj_offsets, adj, extra, old_indices,
                                              old_weights, alive, rank, vh)  # fmt: skip
            places = slot_ranks(bones)
            order = in_rank_order(bones, places)
            hs = mat_h()
            for t in range(frames.shape[0]):
                p = wp.vec3d(frames[t, i])
                for r in range(S):
                    m = transforms[t, order[r]]
                    hs[r] = hs[r] + (m[0] * p[0] + m[1] * p[1] + m[2] * p[2])
            h = mat_h()
            for a in range(S):
                for r in range(S):
                    if places[a] == r:
                        h[a] = hs[r]
            solve_picked(i, h, bones, n_pick, n_own, vh, gram_q, traj_sq, adj_offsets, adj, old_indices,
                         old_weights, adj_weights, alive, ridge_rel, swaps, new_indices, new_weights, errors,
                         rest_rhs)  # fmt: skip
        else:
            # G consecutive vertices a thread (the CPU's), in slot order, from the point rows
            # (bone-major, kernels_transforms.point_rows: a thread streams each bone's frames).
            # Mesh neighbours mostly share bones, so a frame's rows, loaded for the first vertex,
            # are in L1 for the others: the pass over samba's 175 frames took 11% less at G = 3
            # (5% at 2 or 4; benchmarks/weight_solve.py). The same sums in the same order: h is
            # bit for bit the one-vertex pass's. The picks and the solves loop over a runtime
            # count, not unrolled (one copy of their code each); the pass is unrolled, its
            # table in registers, a short last group reading its last vertex again.
            n = rest.shape[0]
            first = (wp.tid() + offset) * G
            count = wp.min(G, n - first)
            picks = ivec_gs()
            n_picks = ivec_g()
            n_owns = ivec_g()
            for u in range(count):
                v = rest[first + u]
                vh = wp.vec4d(v[0], v[1], v[2], wp.float64(1.0))
                bones, n_pick, n_own = pick_bones(first + u, coeffs, bone_basis, gram_q, adj_offsets, adj, extra,
                                                  old_indices, old_weights, alive, rank, vh)  # fmt: skip
                for a in range(S):
                    picks[u * S + a] = bones[a]
                n_picks[u] = n_pick
                n_owns[u] = n_own
            hg = mat_gh()
            for t in range(frames.shape[0]):
                for u in range(G):
                    p = wp.vec3d(frames[t, wp.min(first + u, n - 1)])
                    for a in range(S):
                        b = picks[u * S + a]
                        hg[u * S + a] = hg[u * S + a] + (rows[b, t, 0] * p[0] + rows[b, t, 1] * p[1] + rows[b, t, 2] * p[2])
            for u in range(count):
                v = rest[first + u]
                vh = wp.vec4d(v[0], v[1], v[2], wp.float64(1.0))
                h = mat_h()
                bones = ivec_s()
                for a in range(S):
                    h[a] = hg[u * S + a]
                    bones[a] = picks[u * S + a]
                solve_picked(first + u, h, bones, n_picks[u], n_owns[u], vh, gram_q, traj_sq, adj_offsets, adj,
                             old_indices, old_weights, adj_weights, alive, ridge_rel, swaps, new_indices,
                             new_weights, errors, rest_rhs)  # fmt: skip

    return solve_weights


#: Vertices a thread of the pass in slot order (the CPU's): see the kernel.
GROUP = 3


def weight_kernel(max_influences: int, cand_size: int = 24, by_bone: bool = False, group: int = GROUP):
    """The weight-solve kernel for K = ``max_influences`` (built once per size and order, in its own module).

    ``by_bone``: a vertex a thread, its bones in bone order (CUDA's); otherwise ``group``
    vertices a thread in slot order (the CPU's). The same weights bit for bit either way.
    """
    return _weight_kernel(solve_size_for(max_influences), cand_size, bool(by_bone), 1 if by_bone else int(group))


_NO_ROWS: dict = {}


def _no_rows(device):
    # The point rows where the kernel reads the [T, B] table instead: an empty array, one a device.
    if device.alias not in _NO_ROWS:
        _NO_ROWS[device.alias] = wp.empty((0, 0, 3), dtype=wp.vec4d, device=device)
    return _NO_ROWS[device.alias]


def solve_size_for(max_influences: int) -> int:
    """Unknowns per vertex solve: room for the K current bones plus 4 new candidates."""
    return max(8, max_influences + 4)


def solve_weights(
    frames,
    rest,
    transforms,
    gram_q,
    coeffs,
    bone_basis,
    traj_sq,
    adj_offsets,
    adj,
    extra,
    old_indices,
    old_weights,
    adj_weights,
    new_indices,
    new_weights,
    errors,
    rest_rhs=None,
    rows=None,
    ridge_rel: float = 1e-10,
    cand_size: int = 24,
    rank: int | None = None,
    alive=None,
    swaps: int = 2,
    by_bone: bool | None = None,
):
    """Launch the per-vertex weight solve (see module docstring); writes new_* and errors [N].

    ``alive`` (int32 [B], optional): bones with 0 are never candidates (pruned bones).
    ``swaps``: passes of the swap search that improves the K-subset after the
    truncation (0: truncate and re-solve only).
    ``rest_rhs`` ([N] vec3d, optional): gets ``sum_t A_t^T v'_t`` for the new weights,
    what :func:`~warpskin.ssdr.kernels_correctives.fit_rest` reads instead of the frames.
    ``by_bone``: the pass over the frames takes each vertex's bones in bone order, a vertex a
    thread (default: on CUDA, where that is faster); otherwise :data:`GROUP` vertices a thread
    in slot order. The results are the same bit for bit either way.
    ``rows`` ([B, T, 3] vec4d, optional): scratch for :func:`~warpskin.ssdr.kernels_transforms.point_rows`
    of ``transforms``, what the pass in slot order reads (by bone, it reads ``transforms``).
    """
    device = rest.device
    if alive is None:
        alive = wp.ones(transforms.shape[1], dtype=wp.int32, device=device)
    if rest_rhs is None:
        rest_rhs = wp.empty(rest.shape[0], dtype=wp.vec3d, device=device)
    rank = coeffs.shape[1] if rank is None else min(int(rank), coeffs.shape[1])
    by_bone = device.is_cuda if by_bone is None else bool(by_bone)
    if by_bone:
        rows = _no_rows(device)
    else:
        # (A given scratch covers the bones the candidates can name: the caller's bone count.)
        rows = point_rows(transforms, out=None if rows is None or rows.shape[0] == 0 else rows)
    group = 1 if by_bone else GROUP
    launch(
        weight_kernel(old_indices.shape[1], cand_size, by_bone, group),
        dim=(rest.shape[0] + group - 1) // group,
        inputs=[
            frames, rest, transforms, rows, gram_q, coeffs, bone_basis, traj_sq, adj_offsets, adj, extra,
            old_indices, old_weights, adj_weights, alive, rank, ridge_rel, int(swaps),
            new_indices, new_weights, errors, rest_rhs,
        ],
        device=device,
    )
