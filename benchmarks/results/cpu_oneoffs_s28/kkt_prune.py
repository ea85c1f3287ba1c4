"""How many swap trials an exact KKT test could skip (a probe, not a change).

    python benchmarks/results/cpu_oneoffs_s28/kkt_prune.py ../shared/data/horse_gallop.usdc 10

After ROUNDS rounds of the horse at 30 bones, for 400 random vertices: the simplex QP over 8
candidates (the vertex's bones, then the best single-bone fits), and where it uses more than K=4,
the truncation to the K largest and its QP (what the weight solve does before its swap search).
An entering candidate c whose multiplier grad_c + lambda at that optimum is >= 0 cannot lower
the objective in any swap (the QP on the support plus c is already at its optimum, and every
swap's support lies in it), so its swaps could be skipped exactly. Counts those candidates.
QPs by scipy's SLSQP, not the solver's active set: the counts are an estimate.
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
import numpy as np
import warpskin
from scipy.optimize import minimize
anim = warpskin.load_animation(sys.argv[1])
res = warpskin.decompose(anim, bones=30, device="cpu", seed=0, iterations=int(sys.argv[2]))
sk = res.skinning
rest, idx, w, M = sk.rest.astype(np.float64), sk.indices, sk.weights.astype(np.float64), sk.transforms.astype(np.float64)
F = anim.frames.astype(np.float64)
T, N = F.shape[:2]; B = M.shape[1]; K = 4
vh = np.concatenate([rest, np.ones((N, 1))], 1)
rng = np.random.default_rng(0)
sample = rng.choice(N, 400, replace=False)
P = np.einsum("tbrc,ic->ibtr", M[:, :, :3, :], vh[sample])
A = P.reshape(len(sample), B, T * 3)
b = F[:, sample].transpose(1, 0, 2).reshape(len(sample), T * 3)
G = np.einsum("ibk,ick->ibc", A, A); g = np.einsum("ibk,ik->ib", A, b)
def qp(Gs, gs, x0):
    n = len(gs)
    r = minimize(lambda x: x @ Gs @ x - 2 * gs @ x, x0, jac=lambda x: 2 * Gs @ x - 2 * gs, bounds=[(0, None)] * n,
                 constraints=[{"type": "eq", "fun": lambda x: x.sum() - 1, "jac": lambda x: np.ones(n)}], method="SLSQP",
                 options=dict(ftol=1e-15, maxiter=500))
    x = r.x; x[x < 1e-9] = 0; return x / x.sum()
tot_c = prunable = swapping = 0
for n, i in enumerate(sample):
    own = [int(j) for j, ww in zip(idx[i], w[i]) if ww > 0]
    single = np.diag(G[n]) - 2 * g[n]
    cand = own + [int(c) for c in np.argsort(single) if c not in own][: 8 - len(own)]
    Gs, gs = G[n][np.ix_(cand, cand)], g[n][cand]
    x = qp(Gs, gs, np.ones(len(cand)) / len(cand))
    useful = np.flatnonzero(x > 0)
    if len(useful) <= K: continue
    swapping += 1
    keep = sorted(useful, key=lambda a: -x[a] ** 2 * Gs[a, a])[:K]
    xk = np.zeros(len(cand)); xk[keep] = qp(Gs[np.ix_(keep, keep)], gs[keep], np.ones(K) / K)
    grad = Gs @ xk - gs
    passive = [a for a in keep if xk[a] > 0]
    lam = -grad[passive].mean()
    for c in useful:
        if c in keep: continue
        tot_c += 1
        if grad[c] + lam >= 0: prunable += 1
print("vertices with a swap search", swapping, "of", len(sample), "entering candidates", tot_c, "mu>=0", prunable, round(prunable / max(tot_c, 1), 3))
