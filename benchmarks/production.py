"""Production stages against the plain sequence (issue 14): E_RMS and the time the extra work costs.

horse_gallop (``../shared/data``, never copied) is built into a DCC-like
production stage by :func:`warpskin.synthetic.production.production_stage`
(/World/Char/Geo/body under time-sampled-only translate / non-uniform scale
ops, UVs, normals, materials, a subset, props, camera, light), once with the
body alone and once with a second animated mesh (clothes) and a rigidly
moving prop. Each is decomposed at 30 bones as the ``decompose`` job does
(``warpskin.pipeline.decompose_file``), as a whole asset and as ``--layer``,
and OpenUSD's own skinning of every output is measured against the input's
world-space points. The plain sequence is decomposed the same way.

"extra" times are measured in one process, best of ``--repeat``: reading
(``load_animation(..., scene=True)`` against the plain read) and writing
(``write_production`` against ``write_usd``) of the same result.

    python benchmarks/production.py            # writes benchmarks/results/cpu_production/results.{json,md}
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
DATA = ROOT.parent / "shared" / "data"
BODY, CLOTHES, CRATE = "/World/Char/Geo/body", "/World/Char/Geo/clothes", "/World/Char/Geo/Props/crate"


def baked_e_rms(source: Path, out: Path, mesh: str | None) -> float:
    """OpenUSD's skinning of OUT against IN's world-space points of one mesh (E_RMS)."""
    from warpskin.io import bake_points, load_animation

    reference = load_animation(source, mesh=mesh)
    _, points = bake_points(out, reference.time_codes, mesh=mesh)
    return float(1000.0 * np.sqrt(((points - reference.frames) ** 2).mean()) / reference.bbox_diagonal())


def best_of(repeat: int, call):
    """(seconds of the fastest of ``repeat`` calls, the last result)."""
    best, result = float("inf"), None
    for _ in range(repeat):
        start = time.perf_counter()
        result = call()
        best = min(best, time.perf_counter() - start)
    return best, result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--input", default=str(DATA / "horse_gallop.usdc"))
    parser.add_argument("--bones", type=int, default=30)
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                        help="clustering seeds of the seed sweep (plain and two-mesh, solve only)")
    parser.add_argument("--out", default=str(HERE / "results" / "cpu_production"))
    args = parser.parse_args(argv)

    from warpskin.io import load_animation, validation_errors, write_usd
    from warpskin.io.usd_production import write_production
    from warpskin.pipeline import DecomposeJob, decompose_file
    from warpskin.synthetic.production import production_stage

    source = Path(args.input)
    plain_anim = load_animation(source)
    rows, extra = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        one = production_stage(plain_anim, tmp / "horse_production.usda", clothes=False, rigid_prop=False)
        two = production_stage(plain_anim, tmp / "horse_production_2.usda")
        decompose_file(DecomposeJob(str(source), str(tmp / "warm.usda"), bones=4, iterations=1))  # kernels loaded

        cases = [
            ("plain sequence", source, False, [None]),
            ("production, body", one, False, [BODY]),
            ("production, body, --layer", one, True, [BODY]),
            ("production, body + clothes + rigid prop", two, False, [BODY, CLOTHES]),
            ("production, body + clothes + rigid prop, --layer", two, True, [BODY, CLOTHES]),
        ]
        for name, path, layer, meshes in cases:
            out = tmp / f"out_{len(rows)}.usda"
            job = DecomposeJob(str(path), str(out), bones=args.bones, layer=layer)
            seconds, report = best_of(args.repeat, lambda: decompose_file(job))
            baked = {m or "mesh": baked_e_rms(path, out, m) for m in meshes}
            rows.append({
                "case": name, "e_rms": report.e_rms, "baked_e_rms": baked, "seconds": seconds,
                "solve_seconds": report.solve_seconds, "vertices": report.vertices, "frames": report.frames,
                "meshes": report.meshes, "rigid_meshes": report.rigid_meshes, "output_bytes": out.stat().st_size,
                "validation_errors": len(validation_errors(out)),
            })  # fmt: skip
            print(f"{name}: E_RMS {report.e_rms:.4f}, baked {', '.join(f'{v:.4f}' for v in baked.values())}, "
                  f"{seconds:.2f} s", flush=True)  # fmt: skip

        # The extra work, phase by phase, on the two-mesh stage.
        from warpskin.ssdr import decompose

        extra["read_plain_s"], _ = best_of(args.repeat, lambda: load_animation(source))
        extra["read_production_s"], scene = best_of(args.repeat, lambda: load_animation(two, scene=True))
        result = decompose(plain_anim, args.bones)
        extra["write_plain_s"], _ = best_of(args.repeat, lambda: write_usd(result, tmp / "w_plain.usda"))
        scene_result = decompose(scene, args.bones)
        extra["write_production_s"], _ = best_of(args.repeat, lambda: write_production(scene_result, tmp / "w.usda"))
        extra["write_layer_s"], _ = best_of(
            args.repeat, lambda: write_production(scene_result, two.parent / "w_layer.usda", layer=True))

        # How much of the two-mesh gap is the clustering's start: the same solve, other seeds.
        from warpskin.metrics import world_report

        sweep = {"plain": {}, "two meshes": {}}
        for seed in args.seeds:
            sweep["plain"][seed] = decompose(plain_anim, args.bones, seed=seed).report.e_rms
            sweep["two meshes"][seed] = world_report(decompose(scene, args.bones, seed=seed)).e_rms
        extra_sweep = sweep

    plain = rows[0]["e_rms"]
    for row in rows:
        row["vs_plain"] = row["e_rms"] / plain
    data = {
        "input": source.name, "bones": args.bones, "repeat": args.repeat, "rows": rows, "extra": extra, "seed_sweep": extra_sweep,
        "machine": f"{platform.processor() or platform.machine()}, python {platform.python_version()}",
        "command": "python benchmarks/production.py",
    }  # fmt: skip
    folder = Path(args.out)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "results.json").write_text(json.dumps(data, indent=2) + "\n")
    lines = [
        f"# Production stages against the plain sequence ({source.name}, {args.bones} bones, best of {args.repeat})",
        "",
        "| case | vertices | E_RMS (world) | vs plain | UsdSkel-baked E_RMS per mesh | seconds (job) | solve s | OUT bytes | validator errors |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        baked = ", ".join(f"{v:.4f}" for v in row["baked_e_rms"].values())
        lines.append(f"| {row['case']} | {row['vertices']} | {row['e_rms']:.4f} | {row['vs_plain']:.3f}x | {baked} | "
                     f"{row['seconds']:.2f} | {row['solve_seconds']:.2f} | {row['output_bytes']} | "
                     f"{row['validation_errors']} |")  # fmt: skip
    lines += ["", "Extra work (two-mesh stage against the plain file, same process):", ""]
    lines += [f"- {key}: {value:.3f} s" for key, value in extra.items()]
    lines += ["", "E_RMS (world) by clustering seed (the solve alone):", "", "| case | " +
              " | ".join(f"seed {s}" for s in args.seeds) + " |", "|---|" + "---|" * len(args.seeds)]
    for case, by_seed in extra_sweep.items():
        lines.append(f"| {case} | " + " | ".join(f"{by_seed[s]:.4f}" for s in args.seeds) + " |")
    (folder / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
