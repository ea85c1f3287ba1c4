"""Warm CPU solves of one file with the kernels built for another CPU target (a probe, not a change).

    bash benchmarks/results/cpu_oneoffs_s28/cpu_target.sh ../shared/data/horse_gallop.usdc

TARGET: x86-64-v3 (what warpskin builds and ships) or another clang -target-cpu (x86-64-v4,
znver4: AVX-512); each target compiles into a cache folder of its own (WARP_CACHE_PATH). Prints
the first solve (compiles included on a cold folder) and the median and least of REPEATS warm ones.
"""

import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from warpskin.kernels import binaries  # noqa: E402

path, target, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3])
if target != "x86-64-v3":
    binaries.OPTIONS["cpu_compiler_flags"] = binaries.OPTIONS["cpu_compiler_flags"].replace("x86-64-v3", target)
import warpskin  # noqa: E402

anim = warpskin.load_animation(path)
opts = dict(bones=30, max_influences=4, device="cpu", seed=0)
start = time.perf_counter()
warpskin.decompose(anim, **opts)
first = time.perf_counter() - start
times = []
for _ in range(repeats):
    start = time.perf_counter()
    report = warpskin.decompose(anim, **opts).report
    times.append(time.perf_counter() - start)
print(f"{target:10s} first {first:6.2f} s, warm median {statistics.median(times):.3f} s, least {min(times):.3f} s, "
      f"E_RMS {report.e_rms!r}", flush=True)
