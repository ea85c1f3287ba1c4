#!/bin/bash
# The horse's command as the README runs it (no --quiet: a progress bar, disabled off a terminal),
# before (BEFORE: a tree whose tqdm bar started its monitor thread, keeping the file helper off)
# and after, alternated; wall seconds of whole processes, stdout and stderr to /dev/null.
#   bash benchmarks/results/cpu_oneoffs_s27/progress_helper_ab.sh BEFORE_TREE AFTER_TREE [PAIRS]
before=$1; after=$2; pairs=${3:-10}
data=$(cd "$(dirname "$0")/../../../.." && pwd)/shared/data/horse_gallop.usdc
cd /tmp
for i in $(seq $pairs); do
  for tree in $before $after; do
    s=$(date +%s.%N)
    PYTHONPATH=$tree python -m warpskin decompose $data -o /tmp/ab_$(basename $tree).usda --bones 30 >/dev/null 2>&1
    e=$(date +%s.%N)
    echo "$tree $(echo "$e - $s" | bc)"
  done
done | python3 -c "
import sys, statistics
rows = [l.split() for l in sys.stdin]
trees = list(dict.fromkeys(r[0] for r in rows))
t = {k: [float(r[1]) for r in rows if r[0] == k] for k in trees}
for k in trees:
    print(f'{k}: median {statistics.median(t[k]):.3f} s, min {min(t[k]):.3f} s over {len(t[k])}')
ratios = [b / a for a, b in zip(t[trees[0]], t[trees[1]])]
print(f'median paired ratio after/before: {statistics.median(ratios):.3f}')
"
cmp /tmp/ab_$(basename $before).usda /tmp/ab_$(basename $after).usda && echo "the same output, byte for byte"
