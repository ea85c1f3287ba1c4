"""The clustering's ranking rank: the default 12 against the automatic one (issue 18, item 4).

    python benchmarks/screen_rank.py --out benchmarks/results/cpu_screen_rank

Each case is decomposed twice, the same seed and round count (``--iterations``,
no tolerance stop): ``screen_rank=12`` (every ranking in 12 trajectory
directions, the rule before session 13) and the default (``None``: the clustering
ranks bones in as many directions as keep all but 1e-4 of the energy where that
takes 24 or more, :data:`warpskin.ssdr.subspace.SCREEN_RESIDUAL`). Cases:
synthetic ``NxTxB`` rigs (``warpskin.synthetic.articulated``) and real
sequences ``NAME@B`` from the data folder. Writes ``results.json`` and ``results.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", nargs="+", default=["20000x400x100", "20000x50x100", "horse_gallop@30", "samba@30"])
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--data", default=os.environ.get("WARPSKIN_DATA", str(ROOT.parent / "shared" / "data")))
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).parent))
    import compare
    import warp as wp

    import warpskin
    from warpskin import synthetic
    from warpskin.device import init_warp
    from warpskin.problem import upload
    from warpskin.ssdr.subspace import build_subspace

    init_warp("cpu")
    rows = []
    for case in args.cases:
        if "@" in case:
            name, bones = case.split("@")
            anim, bones = warpskin.load_animation(Path(args.data) / f"{name}.usdc"), int(bones)
        else:
            n, t, bones = (int(x) for x in case.split("x"))
            anim = synthetic.articulated(n, t, bones, seed=0, max_influences=4)[0]
        row = {"case": case, "vertices": anim.vertex_count, "frames": anim.frame_count, "bones": bones}
        row["auto_rank"] = build_subspace(upload(anim, wp.get_device("cpu")), keep="auto").screen_rank
        for label, rank in (("rank_12", 12), ("auto", None)):
            start = time.perf_counter()
            rep = warpskin.decompose(anim, bones, iterations=args.iterations, tolerance=0.0, seed=0,
                                     screen_rank=rank).report  # fmt: skip
            row[label] = {"e_rms": rep.e_rms, "first_e_rms": rep.history[0], "seconds": time.perf_counter() - start}
        rows.append(row)
        print(f"{case}: rank {row['auto_rank']}, E_RMS {row['rank_12']['e_rms']:.4f} (12) -> {row['auto']['e_rms']:.4f}",
              flush=True)  # fmt: skip
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = "python benchmarks/screen_rank.py " + " ".join(sys.argv[1:] if argv is None else argv)
    meta = {"command": command, "machine": compare.machine(), "iterations": args.iterations, "rows": rows}
    (out / "results.json").write_text(json.dumps(meta, indent=1))
    lines = [f"# The clustering's ranking rank, {args.iterations} rounds, CPU; {meta['machine']}", "", f"`{command}`", "",
             "| case | V x T | bones | automatic rank | E_RMS, rank 12 (after round 1) | E_RMS, automatic (after round 1) "
             "| seconds, 12 / automatic |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        a, b = r["rank_12"], r["auto"]
        lines.append(f"| {r['case']} | {r['vertices']} x {r['frames']} | {r['bones']} | {r['auto_rank']} "
                     f"| {a['e_rms']:.4f} ({a['first_e_rms']:.3f}) | {b['e_rms']:.4f} ({b['first_e_rms']:.3f}) "
                     f"| {a['seconds']:.1f} / {b['seconds']:.1f} |")  # fmt: skip
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'results.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
