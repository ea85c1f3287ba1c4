"""The horse's profile (benchmarks/profile_solve.py) with the CUDA pair moments cut into
PAIR_CHUNKS chunks a bone (the environment variable; the module's constant otherwise):

    PAIR_CHUNKS=32 python3 benchmarks/results/gpu_h200_s29/pair_chunks_probe.py $H --bones 30 --device cuda:0 --out OUT.json

The chunk count decides the order of the pair moments' sums, so the results differ from the
default's at round-off.
"""

import os
import sys
from pathlib import Path

root = Path(__file__).resolve().parents[3]
sys.path[:0] = [str(root), str(root / "benchmarks")]

from warpskin.ssdr import kernels_moments as km  # noqa: E402

km.PAIR_CHUNKS = int(os.environ.get("PAIR_CHUNKS", km.PAIR_CHUNKS))
print("PAIR_CHUNKS", km.PAIR_CHUNKS, "chunks for the horse at 30 bones:", km.pair_chunks(30, 8431 * 4))

import profile_solve  # noqa: E402

profile_solve.main(sys.argv[1:])
