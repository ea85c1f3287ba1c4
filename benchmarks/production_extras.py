"""Takes, correctives and given rigs in the production layout (issue 14, item 1) against the plain layout.

horse_gallop (``../shared/data``, never copied) is split into two takes
(frames 0-23 and 24-47, each from time 0) and each is built into a
production stage (:func:`warpskin.synthetic.production.production_stage`,
the body alone, different root motion per take); the same halves are also
written as plain sequences. Decomposed at 30 bones as the ``decompose`` job
does: both takes together (whole asset and ``--layer``), ``--correctives 5``
on the whole gallop, and ``--skeleton-from`` a ``--skeleton`` rig of the
stage. Every E_RMS in the table is OpenUSD's skinning of the written file
(each take selected) against the input's world-space points; "job s" is the
whole job (shared 2-core machine: approximate).

    python benchmarks/production_extras.py     # writes benchmarks/results/cpu_production_extras/results.{json,md}
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
DATA = ROOT.parent / "shared" / "data"
BODY = "/World/Char/Geo/body"


def baked(source: Path, out: Path, mesh: str | None, take: str | None, folder: Path) -> float:
    """E_RMS of OpenUSD's skinning of OUT (``take`` selected) against IN's world points of ``mesh``."""
    from pxr import Usd

    from warpskin.io import bake_points, load_animation
    from warpskin.io.clips import select_clip

    played = out
    if take is not None:
        stage = Usd.Stage.Open(str(out))
        select_clip(stage, take)
        played = folder / f"played_{take}_{out.stem}.usda"
        stage.Export(str(played))
    reference = load_animation(source, mesh=mesh)
    _, points = bake_points(played, reference.time_codes, mesh=mesh)
    return float(1000.0 * np.sqrt(((points - reference.frames) ** 2).mean()) / reference.bbox_diagonal())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--input", default=str(DATA / "horse_gallop.usdc"))
    parser.add_argument("--bones", type=int, default=30)
    parser.add_argument("--out", default=str(HERE / "results" / "cpu_production_extras"))
    args = parser.parse_args(argv)

    from warpskin.io import load_animation, write_animation
    from warpskin.pipeline import DecomposeJob, decompose_file
    from warpskin.synthetic.production import production_stage

    anim = load_animation(args.input)
    half = anim.frame_count // 2
    parts = {"walk": replace(anim, frames=anim.frames[:half], time_codes=np.arange(float(half))),
             "run": replace(anim, frames=anim.frames[half:], time_codes=np.arange(float(anim.frame_count - half)))}
    rows = []

    def job(label, inputs, out, references, **options):
        start = time.perf_counter()
        report = decompose_file(DecomposeJob(inputs, str(out), bones=options.pop("bones", args.bones), **options))
        seconds = time.perf_counter() - start
        per = {name: baked(src, out, mesh, take, out.parent) for name, (src, mesh, take) in references.items()}
        rows.append({"case": label, "e_rms": report.e_rms, "baked": per, "seconds": seconds})
        print(f"{label:45s} E_RMS {report.e_rms:.4f}  baked {per}  {seconds:.1f} s", flush=True)
        return report

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        plain = {n: write_animation(replace(a, name="horse"), tmp / f"{n}_plain.usda") for n, a in parts.items()}
        shot = {n: production_stage(a, tmp / f"{n}.usda", clothes=False, rigid_prop=False,
                                    root_motion=0.5 if n == "walk" else 1.5) for n, a in parts.items()}  # fmt: skip
        whole_plain = write_animation(anim, tmp / "gallop_plain.usda")
        whole = production_stage(anim, tmp / "gallop.usda", clothes=False, rigid_prop=False)
        job("plain, two takes", (str(plain["walk"]), str(plain["run"])), tmp / "plain_takes.usda",
            {n: (plain[n], None, f"{n}_plain") for n in parts})
        job("production, two takes (whole asset)", (str(shot["walk"]), str(shot["run"])), tmp / "takes.usda",
            {n: (shot[n], BODY, n) for n in parts})
        job("production, two takes (--layer)", (str(shot["walk"]), str(shot["run"])), tmp / "takes_layer.usda",
            {n: (shot[n], BODY, n) for n in parts}, layer=True)
        job("plain, --correctives 5", str(whole_plain), tmp / "plain_corr.usda", {"all": (whole_plain, None, None)},
            correctives=5)
        job("production, --correctives 5", str(whole), tmp / "corr.usda", {"all": (whole, BODY, None)}, correctives=5)
        job("plain, --skeleton", str(whole_plain), tmp / "plain_skel.usda", {"all": (whole_plain, None, None)},
            skeleton=True, bones=None)
        job("production, --skeleton", str(whole), tmp / "skel.usda", {"all": (whole, BODY, None)}, skeleton=True,
            bones=None)
        job("plain, --skeleton-from the plain --skeleton rig", str(whole_plain), tmp / "plain_given.usda",
            {"all": (whole_plain, None, None)}, skeleton_from=str(tmp / "plain_skel.usda"), bones=None)
        job("production, --skeleton-from the production rig", str(whole), tmp / "given.usda",
            {"all": (whole, BODY, None)}, skeleton_from=str(tmp / "skel.usda"), bones=None)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"input": Path(args.input).name, "bones": args.bones, "machine": platform.processor() or platform.machine(),
            "command": "python benchmarks/production_extras.py"}  # fmt: skip
    (out / "results.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")
    lines = [f"# Takes, correctives and given rigs: production against plain ({meta['input']}, {args.bones} bones)", "",
             f"Command: `{meta['command']}`. E_RMS from each job's report; baked: OpenUSD's skinning of OUT",
             "against IN's world points (each take selected). Seconds: the whole job, shared 2-core CPU.", "",
             "| case | E_RMS | baked | job s |", "|---|---|---|---|"]
    for r in rows:
        per = ", ".join(f"{k} {v:.4f}" for k, v in r["baked"].items())
        lines.append(f"| {r['case']} | {r['e_rms']:.4f} | {per} | {r['seconds']:.1f} |")
    (out / "results.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
