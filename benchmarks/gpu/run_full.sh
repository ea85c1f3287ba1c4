# One GPU call, in order of need: CUDA tests (default and graphs+levels on), graphs A/B,
# cold start, real sequences against Dem Bones, the 1M case, at size.
cd "$(dirname "$0")/../.."
. benchmarks/gpu/common.sh
timeout 120 python3 -m pytest -q -p no:cacheprovider tests -k "cuda and not batch" 2>&1 | tail -25 > $R/cuda_tests.txt; tail -2 $R/cuda_tests.txt; pack
WARPSKIN_GRAPHS=1 WARPSKIN_TRANSFORM_SCHEDULE=levels timeout 70 python3 -m pytest -q -p no:cacheprovider tests/test_graphs.py tests/test_rebalance.py tests/test_ssdr.py tests/test_transforms.py -k cuda 2>&1 | tail -15 > $R/cuda_tests_on.txt; tail -2 $R/cuda_tests_on.txt; pack
timeout 70 python3 benchmarks/graphs.py --device cuda:0 --data $D --files horse_gallop --repeats 3 --out $R/graphs 2>&1 | tail -12 | tee $R/graphs_log.txt; pack
rm -rf ~/.cache/warp
for tag in cold_cache warm_cache; do
  s=$(date +%s.%N); timeout 40 python3 -m warpskin decompose $H -o /tmp/h.usdc --bones 30 --device cuda:0 --report $R/horse_$tag.json --quiet; e=$(date +%s.%N)
  echo "$tag: whole decompose command $(T $s $e) s" | tee -a $R/cold_start.txt
done
rm -rf ~/.cache/warp
s=$(date +%s.%N); timeout 40 python3 -m warpskin warmup --device cuda:0 > $R/warmup.txt 2>&1; e=$(date +%s.%N); echo "warmup (empty cache): $(T $s $e) s" | tee -a $R/cold_start.txt
s=$(date +%s.%N); timeout 30 python3 -m warpskin decompose $H -o /tmp/h.usdc --bones 30 --device cuda:0 --report $R/horse_after_warmup.json --quiet; e=$(date +%s.%N)
echo "after warmup: whole decompose command $(T $s $e) s" | tee -a $R/cold_start.txt; pack
timeout 100 python3 benchmarks/compare.py --device cuda:0 --data $D --sets horse_gallop samba --bones 30 --no-warm --out $R/compare30 2>&1 | tail -6 | tee $R/compare_log.txt; pack
timeout 90 python3 benchmarks/scale.py --device cuda:0 --profile --only 1000000x1000x100 --out $R/scale_1m.json 2>&1 | tail -25 | tee $R/scale_log.txt; pack
timeout 100 python3 benchmarks/at_size.py --device cuda:0 --cases 50000x200x50 --out $R/at_size 2>&1 | tail -6 | tee $R/at_size_log.txt; pack
