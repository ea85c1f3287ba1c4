"""How far the K-sparse weight step is from the exact best K-subset (issue 20, item 4).

After a normal ``decompose`` (30 rounds), the final transforms are held fixed
and, for a sample of vertices (the worst-fitted ``--sample`` and as many
chosen at random), every support of at most K bones among the vertex's
``--candidates`` best single-bone fits (plus its own bones) is solved exactly:
the affine least squares on that support by its KKT system, kept only when
every weight is non-negative. That minimum is the exact optimum of the
non-negative, affine, K-sparse problem over those candidates, set against the
error of the weights the solver chose (the same float64 numpy arithmetic for
both). A ratio near 1 says the subset choice is not what limits the error.

    python benchmarks/subset_gap.py --sets samba horse_gallop --bones 30 \
        --out benchmarks/results/cpu_subset_gap
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy
sys.path.insert(0, str(HERE))
import compare  # noqa: E402


def vertex_bases(transforms: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """Each bone's motion of one vertex: [T, B, 3] from transforms [T, B, 4, 4] and a rest point."""
    return np.einsum("tbij,j->tbi", transforms[..., :3, :3], rest) + transforms[..., :3, 3]


def exact_best(bases: np.ndarray, target: np.ndarray, candidates: list[int], k: int) -> float:
    """The least squared error over supports of at most k of ``candidates`` (weights >= 0, sum 1)."""
    a = bases[:, candidates].transpose(1, 0, 2).reshape(len(candidates), -1)
    y = target.reshape(-1)
    gram, rhs, const = a @ a.T, a @ y, float(y @ y)
    best = np.inf
    for size in range(1, k + 1):
        for support in itertools.combinations(range(len(candidates)), size):
            s = list(support)
            kkt = np.zeros((size + 1, size + 1))
            kkt[:size, :size] = 2.0 * gram[np.ix_(s, s)]
            kkt[:size, size] = kkt[size, :size] = 1.0
            try:
                sol = np.linalg.solve(kkt, np.concatenate([2.0 * rhs[s], [1.0]]))
            except np.linalg.LinAlgError:
                continue
            w = sol[:size]
            if (w < -1e-12).any():
                continue
            best = min(best, float(w @ gram[np.ix_(s, s)] @ w - 2.0 * w @ rhs[s] + const))
    return best


def one(name: str, data: Path, bones: int, k: int, candidates: int, sample: int, seed: int) -> dict:
    import warpskin
    from warpskin.ssdr.solver import SSDRSolver

    anim = warpskin.load_animation(str(data / f"{name}.usdc"))
    solver = SSDRSolver(anim, bones, max_influences=k)
    solver.initialize(seed=0)
    solver.iterate(iterations=30)
    transforms = solver.transforms.numpy()
    frames, rest = solver.data.frames.numpy().astype(np.float64), solver.data.rest.numpy()
    idx, w = solver.weights.indices.numpy(), solver.weights.weights.numpy()
    n = rest.shape[0]

    def chosen(v: int) -> float:
        fit = np.einsum("tbi,b->ti", vertex_bases(transforms, rest[v])[:, idx[v]], w[v])
        return float(((fit - frames[:, v]) ** 2).sum())

    errors = np.array([chosen(v) for v in range(n)])
    worst = np.argsort(-errors)[:sample]
    rest_of = np.setdiff1d(np.arange(n), worst)
    random = np.random.default_rng(seed).choice(rest_of, min(sample, rest_of.size), replace=False)
    start = time.perf_counter()
    row = {"set": name, "bones": bones, "max_influences": k, "candidates": candidates, "e_rms": solver.history[-1]}
    for label, group in (("worst", worst), ("random", random)):
        exact = []
        for v in group:
            bases = vertex_bases(transforms, rest[v])
            single = ((bases - frames[:, v, None]) ** 2).sum(axis=(0, 2))
            cand = list(np.argsort(single)[:candidates])
            cand += [int(b) for b, x in zip(idx[v], w[v]) if x > 0 and b not in cand]
            exact.append(min(exact_best(bases, frames[:, v], cand, k), errors[v]))
        exact = np.array(exact)
        row[label] = {
            "vertices": int(group.size),
            "share_of_total_error": float(errors[group].sum() / errors.sum()),
            "solver_error": float(errors[group].sum()),
            "exact_error": float(exact.sum()),
            "exact_over_solver": float(exact.sum() / errors[group].sum()),
            "vertices_better_by_1pct": float(np.mean(exact < 0.99 * errors[group])),
        }
    row["check_seconds"] = time.perf_counter() - start
    return row


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=HERE.parent.parent / "shared" / "data")
    ap.add_argument("--sets", nargs="+", default=["samba", "horse_gallop"])
    ap.add_argument("--bones", type=int, default=30)
    ap.add_argument("--max-influences", type=int, default=4)
    ap.add_argument("--candidates", type=int, default=10, help="best single-bone fits per vertex searched")
    ap.add_argument("--sample", type=int, default=300, help="worst-fitted vertices, and as many random ones")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    rows = []
    for name in args.sets:
        row = one(name, args.data, args.bones, args.max_influences, args.candidates, args.sample, args.seed)
        rows.append(row)
        print(json.dumps({k: row[k] for k in ("set", "e_rms")} | {g: row[g]["exact_over_solver"] for g in ("worst", "random")}),
              flush=True)  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps({"machine": compare.machine(), "rows": rows}, indent=1))
    lines = ["| sequence | bones | E_RMS | vertices | their share of the error | exact best / solver's | vertices >1% better |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        for g in ("worst", "random"):
            x = r[g]
            lines.append(f"| {r['set']} | {r['bones']} | {r['e_rms']:.4f} | {x['vertices']} {g} | "
                         f"{x['share_of_total_error']:.1%} | {x['exact_over_solver']:.4f} | {x['vertices_better_by_1pct']:.1%} |")  # fmt: skip
    (args.out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
