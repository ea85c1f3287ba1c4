"""warpskin on a GPU against Dem Bones at sizes Dem Bones can still finish (issue 18, item 5).

Each case is a synthetic articulated rig (``warpskin.synthetic.articulated``,
NxTxB) written to a temporary USD stage, so both sides read the same file:

* warpskin: the whole ``warpskin decompose`` command on ``--device`` (default
  ``cuda:0``), re-skinned by OpenUSD's ``UsdSkel.BakeSkinning`` for E_RMS
  (``compare.run_warpskin``), and a warm in-process solve (``compare.run_warm``);
* Dem Bones: ``py_dem_bones`` with its defaults on every core of the same host,
  its ``compute()`` timed alone (``compare.py``'s worker, no per-iteration curve);

at the same bone count B, K influences and iteration count. The real sequences
are ``compare.py``'s job (run it in the same device call). Writes
``results.json`` and ``results.md`` into ``--out`` after every case.

    python benchmarks/at_size.py --device cuda:0 --cases 50000x200x50 100000x300x100 --out DIR
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy
sys.path.insert(0, str(HERE))
import compare  # noqa: E402  (the shared measurement functions)

CASES = ("50000x200x50", "100000x300x100")


def parse(text: str) -> tuple[int, int, int]:
    n, t, b = (int(x) for x in text.lower().split("x"))
    return n, t, b


def table(rows: list[dict], title: str) -> str:
    head = (
        "| case | bones used (warpskin / Dem Bones) | warpskin E_RMS | Dem Bones E_RMS | warpskin s (command) "
        "| warpskin s (solve) | warpskin s (warm solve) | Dem Bones s (compute) | speed-up (command / solve / warm) |"
    )
    lines = [f"### {title}", "", head, "|" + "---|" * 9]

    def f(x, fmt):
        return format(x, fmt) if isinstance(x, (int, float)) else "—"

    for r in rows:
        w, m, d = r.get("warpskin", {}), r.get("warm", {}), r.get("dembones", {})
        ratio = [d.get("seconds", float("nan")) / x if isinstance(x, float) and x > 0 else float("nan")
                 for x in (w.get("seconds"), w.get("solve_seconds"), m.get("seconds"))]  # fmt: skip
        lines.append(
            f"| {r['case']} | {w.get('bones_used', '—')} / {d.get('bones_used', '—')} | {f(w.get('e_rms'), '.3f')} "
            f"| {f(d.get('e_rms'), '.3f')} | {f(w.get('seconds'), '.2f')} | {f(w.get('solve_seconds'), '.2f')} "
            f"| {f(m.get('seconds'), '.3f')} | {f(d.get('seconds'), '.2f')} "
            f"| {' / '.join(f(x, '.1f') + 'x' for x in ratio)} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", nargs="+", default=list(CASES), help="NxTxB synthetic rigs")
    p.add_argument("--max-influences", type=int, default=4)
    p.add_argument("--iterations", type=int, default=30)
    p.add_argument("--device", default="cuda:0")
    p.add_argument("--no-dembones", action="store_true")
    p.add_argument("--out", type=Path, default=HERE / "results" / "at_size")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    from warpskin import synthetic
    from warpskin.io import write_animation

    title = (
        f"K={args.max_influences}, {args.iterations} iterations, warpskin on {args.device}"
        f"{compare.gpu_name(args.device)}; Dem Bones (its defaults) on {os.cpu_count()} cores; "
        f"machine: {compare.machine()}"
    )
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in args.cases:
            n, t, b = parse(case)
            start = time.perf_counter()
            anim, _, _ = synthetic.articulated(n, t, b, seed=0, max_influences=args.max_influences)
            path = write_animation(anim, Path(tmp) / f"rig_{case}.usdc")
            del anim
            row = {"case": case, "vertices": n, "frames": t, "bones": b, "generate_seconds": time.perf_counter() - start}
            print(f"{case}: written in {row['generate_seconds']:.1f} s", flush=True)
            row["warpskin"] = compare.run_warpskin(path, b, args.max_influences, args.iterations, args.device, Path(tmp))
            row["warm"] = compare.run_warm(path, b, args.max_influences, args.iterations, args.device)
            if not args.no_dembones:
                row["dembones"] = compare._run_worker("dembones", path, b, args.max_influences, args.iterations,
                                                      "--no-curve")  # fmt: skip
            rows.append(row)
            md = table(rows, title)
            (args.out / "results.md").write_text(md)
            (args.out / "results.json").write_text(json.dumps({"title": title, "rows": rows}, indent=1, default=str))
            print(md.splitlines()[-1], flush=True)
    print(table(rows, title))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
