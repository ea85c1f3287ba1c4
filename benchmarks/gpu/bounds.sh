# Register caps on the frame-reading kernels (CUDA __launch_bounds__(256, blocks): at most
# 65536 / (256 x blocks) registers a thread), each variant in a copy of the tree, timed per kernel
# at 200k x 1000 x 100 (rounds 2-3, Warp's CUDA timing). Run from the repository root, after common.sh.
# $BOUNDS (space-separated names) runs only those variants (default: all); $CASE and $ITER
# change the size and the iterations (default 200000x1000x100, 6).
variant() {  # name, file, python replacement (old -> new)
  [ -n "$BOUNDS" ] && [[ " $BOUNDS " != *" $1 "* ]] && return
  rm -rf /tmp/v_$1 && mkdir -p /tmp/v_$1 && cp -r warpskin benchmarks /tmp/v_$1/
  [ -n "$2" ] && python3 - "$@" <<'PY'
import sys
name, path, old, new = sys.argv[1:5]
p = f"/tmp/v_{name}/{path}"; s = open(p).read(); assert old in s, (name, old); open(p, "w").write(s.replace(old, new))
PY
  (cd /tmp/v_$1 && PYTHONPATH=/tmp/site:/tmp/v_$1 timeout ${VTIME:-150} python3 benchmarks/scale.py --device cuda:0 --only ${CASE:-200000x1000x100} --iterations ${ITER:-6} --profile --out $R/bounds_$1.json > $R/bounds_$1.txt 2>&1; head -12 $R/bounds_$1.txt)
}
# Session 14's first files (results/gpu_h100_s14/bounds_{base,moments2,weights2,weights3}.txt) came
# from 05358df, before the caps, with variants that added them (moments2: the frame moments at two
# blocks, weights2/3: the weight solve at two or three). bounds_split_*.txt came from a tree that ran
# the weight solve as three kernels on CUDA (pick, frame sums, solve; "fused": one kernel, as kept);
# not kept, so not reproducible here. The variants below take one kept cap off, or try the next.
variant base
variant uncapped_moments warpskin/ssdr/kernels_moments.py "@wp.kernel(launch_bounds=(256, 2))
def _frame_moments(" "@wp.kernel
def _frame_moments("
variant uncapped_weights warpskin/ssdr/kernels_weights.py 'launch_bounds=(256, 2))
    def solve_weights(' ')
    def solve_weights('
variant weights3 warpskin/ssdr/kernels_weights.py 'launch_bounds=(256, 2))
    def solve_weights(' 'launch_bounds=(256, 3))
    def solve_weights('
variant pair2 warpskin/ssdr/kernels_moments.py "@wp.kernel
def _pair_moments(" "@wp.kernel(launch_bounds=(256, 2))
def _pair_moments("
# Session 15: the weight solve's frame pass in slot order on CUDA too (the default takes the
# bones in bone order there; both kernels ship).
variant slot_order warpskin/ssdr/kernels_weights.py "by_bone = device.is_cuda if by_bone is None" "by_bone = False if by_bone is None"
# Session 15: how many (vertex, frame) pairs a split looks at. Lease 1 ran split18 and split17
# from a tree at 2^20 (e5d92b1; split17 as an ad hoc call of variant()); the tree now has 2^17,
# so these variants put back 2^20 and 2^18. For the 1M case: CASE=1000000x1000x100 ITER=30 VTIME=280.
variant split20 warpskin/ssdr/rebalance.py "SPLIT_POINT_FRAMES = 1 << 17" "SPLIT_POINT_FRAMES = 1 << 20"
variant split18 warpskin/ssdr/rebalance.py "SPLIT_POINT_FRAMES = 1 << 17" "SPLIT_POINT_FRAMES = 1 << 18"
# Session 15: decompose's frames checked on the host again (validate()'s own pass) rather than in
# the upload's normalising kernel.
variant hostcheck warpskin/ssdr/solver.py "anim = as_animation(anim).validate(frames=False)" "anim = as_animation(anim).validate()"
# Session 16: the upload's pinned staging buffers (three, allocated by each upload) back at
# 128 MiB (64 MiB since: upload/upload.json), and filled by all the host's cores, not 8.
variant chunk128 warpskin/problem.py "UPLOAD_CHUNK_BYTES = 1 << 26" "UPLOAD_CHUNK_BYTES = 1 << 27"
variant fillall warpskin/problem.py "pieces = max(1, min(threads, 8))" "pieces = max(1, threads)"
