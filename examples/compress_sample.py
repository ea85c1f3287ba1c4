"""Part III in a few lines: reduce a dense rig to 4 influences, then compress it to two layers.

    python examples/compress_sample.py [--out /tmp/warpskin_compress]

Reads ``usd_samples/creature_dense.usdc`` (a UsdSkel rig with up to 8
influences per vertex), writes the reduced rig and the two-layer rig, reads
the two-layer factors back and checks that the standard UsdSkel weights of the
file equal D . A. ``--picture PNG`` also draws where the two-layer rig departs
from the dense one (the README's compression picture).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from dataclasses import replace

import warpskin
from warpskin.evaluate import evaluate
from warpskin.io import load_skinned

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path(tempfile.mkdtemp(prefix="warpskin_compress_")))
    p.add_argument("--picture", type=Path, help="write the two-layer rig's error picture here")
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    dense = load_skinned(ROOT / "usd_samples" / "creature_dense.usdc")
    # The solvers take and give arrays; the rig's animation and skeleton carry over to the files.
    skinning, reduced = warpskin.reduce_weights(dense.skinning, 4)
    warpskin.write_usd(replace(dense, skinning=skinning, report=reduced), args.out / "creature_k4.usda")
    faces = (dense.animation.face_counts, dense.animation.face_indices)
    factors, two = warpskin.compress(dense.skinning, 8, faces=faces)
    compressed = replace(dense, skinning=factors.skinning(), report=two, two_layer=factors)
    path = warpskin.write_two_layer(compressed, args.out / "creature_two_layer.usda")

    factors = warpskin.load_two_layer(path)
    written = load_skinned(path).skinning.dense_weights()
    assert np.allclose(written, factors.dense_weights(), atol=1e-5), "UsdSkel weights differ from D . A"
    print(f"dense rig: {dense.skinning.max_influences} influences, {dense.skinning.bone_count} bones")
    print(f"reduce to K=4: E_RMS {reduced.e_rms:.4f} against the dense rig -> {args.out / 'creature_k4.usda'}")
    print(f"two-layer, 8 virtual bones: E_RMS {two.e_rms:.4f} -> {path}")
    if args.picture:
        # Judged by OpenUSD's own skinning of the written file, against the dense rig's motion.
        judged = evaluate(dense.animation, path)
        judged.render(args.picture, size=(1200, 600), title=(
            f"creature_dense -> two layers, 8 virtual bones over {dense.skinning.bone_count}: "
            f"E_RMS {judged.e_rms:.3f} against the dense rig"))
        print(f"picture -> {args.picture}")


if __name__ == "__main__":
    main()
