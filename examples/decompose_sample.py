"""Part I in a few lines: decompose a sample, write UsdSkel, judge it as UsdSkel plays it.

    python examples/decompose_sample.py [IN] [--bones 14] [--out creature_rig.usda]

Loads ``usd_samples/creature.usdc`` (or IN), fits 14 bones with at most 4
influences per vertex (SSDR), writes the UsdSkel asset, then re-reads it with
OpenUSD's own skinning and checks that it reproduces decompose's figures.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import warpskin
from warpskin.evaluate import evaluate
from warpskin.info import format_info, stage_info

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("input", nargs="?", default=str(ROOT / "usd_samples" / "creature.usdc"))
    parser.add_argument("--bones", type=int, default=14)
    parser.add_argument("--out", default="creature_rig.usda")
    args = parser.parse_args(argv)

    anim = warpskin.load_animation(args.input)  # MeshAnimation: rest [N, 3], frames [T, N, 3]
    result = warpskin.decompose(anim, bones=args.bones, max_influences=4)
    print(f"decompose: E_RMS {result.report.e_rms:.4f} in {result.report.seconds:.2f} s")
    path = warpskin.write_usd(result, args.out)

    print(format_info(stage_info(path)))  # what was written
    ev = evaluate(anim, path)  # UsdSkel.BakeSkinning of the file, at the animation's time codes
    worst = ", ".join(f"{t:g} ({e:.4f})" for t, e in ev.worst_frames(3))
    print(f"evaluate: E_RMS {ev.e_rms:.4f}, max error {ev.max_error:.3f}; worst frames {worst}")
    assert abs(ev.e_rms - result.report.e_rms) <= 1e-3 * result.report.e_rms + 1e-4
    return 0


if __name__ == "__main__":
    sys.exit(main())
