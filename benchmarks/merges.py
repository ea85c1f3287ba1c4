"""Where the clustering's merge-split moves pay: E_RMS with ``init_merges`` 0, 2 and the default.

Each row is one sequence (``NAME@F``: F evenly spaced frames, few poses, as in
``quality.py``; ``production@two-mesh``: horse_gallop's procedural production
stage with clothes and a rigid prop, several connected parts) at one bone
count, solved three times with the Python API: no merge-split moves, two, and
the default (:func:`warpskin.ssdr.clustering.default_merges`). E_RMS is the
solver's world-unit error (K=4, 30 iterations, split/merge on as by default);
the seconds are the clustering's (``init_seconds``).

    python benchmarks/merges.py --out benchmarks/results/cpu_merges
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path


HERE = Path(__file__).resolve().parent

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy
sys.path.insert(0, str(HERE))
import compare  # noqa: E402
from quality import sequence  # noqa: E402

DEFAULT_ROWS = ["horse_gallop:20", "horse_gallop:30", "samba:30", "dembones_bone:30", "horse_gallop@9:30",
                "horse_gallop@15:30", "horse_gallop@24:30", "samba@12:30", "dembones_bone@10:30",
                "production@two-mesh:30"]  # fmt: skip


def animation(name: str, data: Path, workdir: Path):
    """The animation for a row's set name (see the module docstring)."""
    import warpskin

    if name == "production@two-mesh":
        from warpskin.synthetic.production import production_stage

        stage = production_stage(warpskin.load_animation(str(data / "horse_gallop.usdc")), workdir / "two.usda")
        return warpskin.load_animation(str(stage), scene=True)
    return warpskin.load_animation(str(sequence(name, data, workdir)))  # NAME@F as quality.py makes it


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=HERE.parent.parent / "shared" / "data")
    ap.add_argument("--rows", nargs="+", default=DEFAULT_ROWS, help="SET:BONES")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    import warpskin
    from warpskin.ssdr.clustering import default_merges, several_parts
    from warpskin.ssdr.solver import SSDRSolver

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for spec in args.rows:
            name, bones = spec.rsplit(":", 1)
            anim = animation(name, args.data, Path(tmp))
            probe = SSDRSolver(anim, int(bones))
            row = {"set": name, "bones": int(bones), "frames": anim.frame_count,
                   "several_parts": several_parts(probe.data)}  # fmt: skip
            row["default_merges"] = default_merges(anim.frame_count, row["several_parts"])
            del probe
            for label, merges in (("0", 0), ("2", 2), ("default", None)):
                rep = warpskin.decompose(anim, int(bones), init_merges=merges).report
                row[f"e_rms_{label}"], row[f"init_seconds_{label}"] = rep.e_rms, rep.init_seconds
            rows.append(row)
            print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps({"machine": compare.machine(), "rows": rows}, indent=1))
    lines = ["| sequence | T | bones | several parts | default merges | E_RMS, 0 | E_RMS, 2 | E_RMS, default | init s, 0 / 2 |",
             "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        lines.append(f"| {r['set']} | {r['frames']} | {r['bones']} | {'yes' if r['several_parts'] else 'no'} | "
                     f"{r['default_merges']} | {r['e_rms_0']:.4f} | {r['e_rms_2']:.4f} | {r['e_rms_default']:.4f} | "
                     f"{r['init_seconds_0']:.2f} / {r['init_seconds_2']:.2f} |")  # fmt: skip
    (args.out / "results.md").write_text(f"{compare.machine()}\n\n" + "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
