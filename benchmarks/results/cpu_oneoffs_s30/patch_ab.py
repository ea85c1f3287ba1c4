"""The patch-split path, the same clustering states (labels, transforms) bit for bit in two trees:

    python benchmarks/results/cpu_oneoffs_s30/patch_ab.py; PYTHONPATH=.gpu/s30b python benchmarks/results/cpu_oneoffs_s30/patch_ab.py

(.gpu/s30b = git archive d967dcf warpskin). Prints a hash of every state of three seeds and the E_RMS of
a decompose of the two-part tube; see patch_ab.txt.
"""

import hashlib
import sys
from pathlib import Path

import warp as wp

wp.config.quiet = True
sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "tests"))  # the two-part tube of test_robustness
import test_robustness as tr  # noqa: E402

from warpskin import ssdr  # noqa: E402
from warpskin.ssdr.clustering import cluster_states  # noqa: E402
from warpskin.ssdr.solver import SSDRSolver  # noqa: E402

anim, truth = tr._tube()
two = tr._two_parts(anim, truth, truth.transforms)
solver = SSDRSolver(two, 6, device="cpu")
h = hashlib.sha256()
for seed in (0, 1, 2):
    for labels, transforms in cluster_states(solver.data, 6, seed=seed, split="patch", merges=2, subspace=solver.subspace):
        h.update(labels.numpy().tobytes()); h.update(transforms.numpy().tobytes())
r = ssdr.decompose(two, bones=4, max_influences=2, iterations=30)
print(h.hexdigest()[:16], repr(r.report.e_rms))
