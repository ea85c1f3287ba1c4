# One-off (session 31): where the CPU's split launches wait, per kernel (run from the repository root:
# python benchmarks/results/cpu_oneoffs_s31/imbalance.py > benchmarks/results/cpu_oneoffs_s31/imbalance.txt).
# Three warm horse solves at 30 bones; for each split launch, when the calling thread's chunk and
# the pool's chunk ended (from the launch start); |diff| summed: one core idle that long.
import collections, warpskin, warp as wp
wp.config.quiet=True
from warpskin.kernels import launch as L
a=warpskin.load_animation('../shared/data/horse_gallop.usdc')
warpskin.decompose(a,30,seed=0)
stats=collections.defaultdict(lambda:[0,0.0,0.0,0.0])
orig=L._rebalance
def reb(split, bounds, ends):
    s=stats[split[1]]; s[0]+=1; s[1]+=ends[0]; s[2]+=ends[1]; s[3]+=abs(ends[0]-ends[1])
    return orig(split,bounds,ends)
L._rebalance=reb
for _ in range(3): warpskin.decompose(a,30,seed=0)
tot=sum(v[3] for v in stats.values())/3
print("total |main-pool| per solve ms", round(tot*1e3,1))
for k,v in sorted(stats.items(), key=lambda kv:-kv[1][3])[:12]:
    print(f"{k:45s} n={v[0]//3:4d} main {v[1]/3*1e3:7.1f} pool {v[2]/3*1e3:7.1f} |diff| {v[3]/3*1e3:6.1f} ms")
