"""Make the README's pictures from the samples, through the public API.

    python examples/make_pictures.py [--out docs/images] [--size 1200x600]

Decomposes ``usd_samples/creature.usdc`` (14 bones) and ``usd_samples/tube.usdc``
(3 bones), writes the results to a temporary folder, judges them with
:func:`warpskin.evaluate.evaluate` (UsdSkel's own skinning) and writes:

* ``creature_evaluate.png``: per-vertex error heat map beside the dominant bones;
* ``creature_curve.png``: E_RMS per frame;
* ``creature_true_rig.png``: the generator's true rig (a 14-joint tree), to
  show how joints and bones are drawn for a skeleton with a hierarchy;
* ``tube_evaluate.png``: the tube decomposed with one bone too few (3 for a
  4-bone bend): the error gathers where the missing joint should be.

It checks its own results: evaluate agrees with decompose's report, every
PNG has the size asked and stays under 300 KB.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import warpskin
from warpskin import synthetic
from warpskin.evaluate import evaluate
from warpskin.model import Decomposition
from warpskin.render import parse_size, png_size

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "usd_samples"

#: Every picture must stay small enough for the repository.
SIZE_LIMIT = 300 * 1024


def decompose_and_judge(name: str, bones: int, folder: Path, max_influences: int = 4):
    """Decompose a sample, write it as UsdSkel, re-read it with UsdSkel: (evaluation, report)."""
    anim = warpskin.load_animation(SAMPLES / f"{name}.usdc")
    result = warpskin.decompose(anim, bones=bones, max_influences=max_influences, seed=0)
    rig = warpskin.write_usd(result, folder / f"{name}_{bones}_bones.usdc")
    ev = evaluate(anim, rig)
    report = result.report
    assert abs(ev.e_rms - report.e_rms) <= 1e-3 * report.e_rms + 1e-4, (ev.e_rms, report.e_rms)
    print(f"{name}: {bones} bones, E_RMS {ev.e_rms:.4f} (decompose said {report.e_rms:.4f}), "
          f"max error {ev.max_error:.3f}")  # fmt: skip
    return ev


def check(path: Path, size: tuple[int, int]) -> None:
    assert png_size(path) == size, (path, png_size(path))
    assert 0 < path.stat().st_size < SIZE_LIMIT, (path, path.stat().st_size)
    print(f"wrote {path} ({path.stat().st_size // 1024} KiB)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(ROOT / "docs" / "images"), help="folder of the PNGs (default docs/images)")
    parser.add_argument("--size", default="1200x600", help="pixel size of every picture (default 1200x600)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    size = parse_size(args.size)

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        creature = decompose_and_judge("creature", 14, folder)
        check(creature.render(out / "creature_evaluate.png", size=size), size)
        check(creature.plot(out / "creature_curve.png", size=size), size)

        # Too few bones for the tube's 4-bone bend: the error gathers where a joint is missing.
        tube = decompose_and_judge("tube", 3, folder, max_influences=2)
        title = f"tube with 3 bones for a 4-bone bend: E_RMS {tube.e_rms:.3g}, max error {tube.max_error:.3g}"
        check(tube.render(out / "tube_evaluate.png", size=size, title=title), size)

        # The generator's true rig has a skeleton: joints and bones are drawn on the bone panel.
        anim, skinning, skeleton = synthetic.creature(seed=0)
        true_rig = warpskin.write_usd(Decomposition(anim, skinning, skeleton, {}), folder / "creature_true.usdc")
        truth = evaluate(SAMPLES / "creature.usdc", true_rig)
        assert truth.e_rms < 1e-3, truth.e_rms
        title = f"creature: the generator's true rig ({skeleton.joint_count} joints), E_RMS {truth.e_rms:.1g}"
        check(truth.render(out / "creature_true_rig.png", size=size, title=title), size)
    return 0


if __name__ == "__main__":
    sys.exit(main())
