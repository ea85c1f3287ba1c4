"""The full-precision E_RMS of seeded decompositions, to compare trees (PYTHONPATH=TREE).

    PYTHONPATH=.gpu/s28a python benchmarks/results/cpu_oneoffs_s28/same_erms.py ../shared/data/horse_gallop.usdc ../shared/data/samba.usdc

(run from the repository root: without PYTHONPATH it imports this checkout's warpskin.)
"""

import sys
import warpskin

for path in sys.argv[1:]:
    anim = warpskin.load_animation(path)
    for seed in (0, 1):
        report = warpskin.decompose(anim, bones=30, device="cpu", seed=seed).report
        print(f"{warpskin.__file__.rsplit('/warpskin/', 1)[0]} {path.rsplit('/', 1)[-1]} seed {seed}: "
              f"E_RMS {report.e_rms!r}, {report.iterations} rounds")
