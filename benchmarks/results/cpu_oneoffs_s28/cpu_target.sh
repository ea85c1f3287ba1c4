#!/usr/bin/env bash
# Three rounds of the three targets, alternated, 5 warm solves each (see cpu_target.py).
set -euo pipefail
here=$(dirname "$0")
for round in 1 2 3; do
  for target in x86-64-v3 x86-64-v4 znver4; do
    mkdir -p "/tmp/warp_cache_$target"
    if [ "$target" = x86-64-v3 ]; then python "$here/cpu_target.py" "$1" "$target" 5
    else WARP_CACHE_PATH="/tmp/warp_cache_$target" python "$here/cpu_target.py" "$1" "$target" 5; fi
  done
done
