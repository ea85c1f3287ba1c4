# One-off (session 31), with interleave.diff applied to warpskin/kernels/launch.py: warm horse solves
# alternating the weight solve cut into 2 x INTERLEAVE pieces taken in turn by the two threads
# against the usual two chunks (python benchmarks/results/cpu_oneoffs_s31/interleave.py horse_gallop 2 4).
import time, statistics as st, sys, warpskin, warp as wp
wp.config.quiet=True
from warpskin.kernels import launch as L
name = sys.argv[1]; modes=[0]+[int(x) for x in sys.argv[2:]]
a=warpskin.load_animation(f'../shared/data/{name}.usdc')
warpskin.decompose(a,30,seed=0)
res={m:[] for m in modes}; e={}
for rep in range(8):
    for m in (modes if rep%2==0 else modes[::-1]):
        L.INTERLEAVE=m; t=time.perf_counter(); r=warpskin.decompose(a,30,seed=0); res[m].append(time.perf_counter()-t); e[m]=r.report.e_rms
for m in modes: print(name, "interleave", m, "median", round(st.median(res[m]),4), "min", round(min(res[m]),4), "E_RMS", repr(e[m]))
