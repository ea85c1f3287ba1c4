#!/usr/bin/env bash
# Build the package the device machine needs (it has Python 3.12, numpy, scipy and pytest,
# nothing else, and no network): every wheel of ../shared/tools/device-wheels plus hypothesis
# and sortedcontainers (for tests/test_kernels.py), with warp-lang swapped for $WARP_VERSION
# (default 1.20.1: the version the package ships kernels for, and what a fresh venv installs),
# unpacked, with the shared data, in one xz tar cut into 4 parts of ~40 MB (.gpu/xz_00..03,
# ignored), so that each part travels with the tree inside one call's 64 MiB. About 4 minutes
# on 2 cores.
#
# Then, on the `device` tool, back to back (a machine stays warm ~30 s between calls):
#   1. command `mkdir -p /tmp/p && cp .gpu/xz_00 /tmp/p/`, carry [".gpu/xz_00"]
#   2. the same for .gpu/xz_01 and .gpu/xz_02
#   3. `mkdir -p /tmp/p && cp .gpu/xz_03 /tmp/p/ && bash benchmarks/gpu/run_step.sh tests`, carry [".gpu/xz_03"]
#   4. then, one call each: `bash benchmarks/gpu/run_step.sh graphs`, `... scale`, `... cold`
#      (run_short.sh runs all four in one call, but a machine taken back mid-call returns nothing)
# Results come back as $OUT/results.tgz (packed after every step, so a timeout keeps what ran).
set -euo pipefail
cd "$(dirname "$0")/../.."
work=$(mktemp -d)
mkdir -p .gpu "$work/site312" "$work/pack/data"
if ! ls .gpu/part_* >/dev/null 2>&1; then ../shared/tools/device-wheels; fi
cat .gpu/part_* | tar -C "$work" -xf -
rm -f "$work"/whl/warp_lang-*.whl
python -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 -d "$work/whl" hypothesis==6.155.2 sortedcontainers==2.4.0 \
  "warp-lang==${WARP_VERSION:-1.20.1}"
for w in "$work"/whl/*.whl; do python -m zipfile -e "$w" "$work/site312"; done
cp ../shared/data/*.usdc "$work/pack/data/"
tar -C "$work" -cf - site312 pack/data | xz -T2 -6 > "$work/all.tar.xz"
rm -f .gpu/xz_*
split -n 4 -d "$work/all.tar.xz" .gpu/xz_
rm -rf "$work"
ls -la .gpu/xz_*
