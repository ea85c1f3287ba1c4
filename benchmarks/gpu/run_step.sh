# One step per call (a machine taken back mid-call returns nothing, so short
# calls keep what ran): `bash benchmarks/gpu/run_step.sh suite|tests|graphs|scale|cold|compare|atsize`
# (suite: every CUDA test; tests: the solver's files, default then graphs+levels on; hostprof: the
# 1M case's round clock and host profile; ncu: Nsight Compute on the two frame-reading kernels;
# horse: where one horse solve spends its time; traffic: the horse's launches and reads by call site; stages: the weight solve cut short after each step; kab DIR: per-kernel A/B of the horse and the 1M case; ab DIR: whole commands against DIR's package; first: the first solve's one-off costs; bounds: register-cap variants; tree DIR: the 1M case with another commit's package; upload: the frames' copy; parts: the
# round's two big kernels taken apart). The first
# call also unpacks the package (install.sh); results so far come back in $OUT/results.tgz.
cd "$(dirname "$0")/../.."
. benchmarks/gpu/common.sh
case "$1" in
  suite)
    timeout 420 python3 -m pytest -q -p no:cacheprovider tests -k "cuda and not batch" 2>&1 | tail -25 > $R/cuda_tests.txt; tail -2 $R/cuda_tests.txt; pack ;;
  tests)
    timeout 160 python3 -m pytest -q -p no:cacheprovider tests/test_kernels.py tests/test_weights.py tests/test_ssdr.py tests/test_graphs.py tests/test_rebalance.py tests/test_transforms.py tests/test_binaries.py -k "cuda or shipped" 2>&1 | tail -20 > $R/cuda_tests.txt; tail -2 $R/cuda_tests.txt; pack
    WARPSKIN_GRAPHS=1 WARPSKIN_TRANSFORM_SCHEDULE=levels timeout 50 python3 -m pytest -q -p no:cacheprovider tests/test_graphs.py tests/test_rebalance.py tests/test_ssdr.py -k cuda 2>&1 | tail -15 > $R/cuda_tests_on.txt; tail -2 $R/cuda_tests_on.txt; pack ;;
  graphs)
    timeout 50 python3 benchmarks/graphs.py --device cuda:0 --data $D --files horse_gallop --repeats 3 --out $R/graphs 2>&1 | tail -12 | tee $R/graphs_log.txt; pack ;;
  scale)
    timeout 300 python3 benchmarks/scale.py --device cuda:0 --profile --only 1000000x1000x100 --out $R/scale_1m.json 2>&1 | tail -25 | tee $R/scale_log.txt; pack ;;
  hostprof)
    timeout 200 python3 benchmarks/scale.py --device cuda:0 --only 1000000x1000x100 --host-profile 30 --out $R/scale_1m_host.json 2>&1 | tail -60 | tee $R/scale_1m_host_log.txt; pack ;;
  ncu)
    NCU=$(command -v ncu || ls /opt/nvidia/nsight-compute/*/ncu 2>/dev/null | head -1)
    timeout 300 $NCU --clock-control none -k regex:"solve_weights|frame_moments|pair_moments" --launch-skip 6 --launch-count 3 \
      --section SpeedOfLight --section LaunchStats --section Occupancy --section MemoryWorkloadAnalysis --section WarpStateStats --section ComputeWorkloadAnalysis \
      python3 benchmarks/scale.py --device cuda:0 --only 200000x1000x100 --iterations 4 --out $R/scale_ncu.json > $R/ncu.txt 2>&1; tail -5 $R/ncu.txt; pack ;;
  traffic)  # the horse's launches, graph replays, reads and writes by phase and call site (benchmarks/host_traffic.py)
    timeout 100 python3 benchmarks/host_traffic.py $H --bones 30 --device cuda:0 --top 15 --out $R/traffic_horse.json > $R/traffic_horse.txt 2>&1; head -8 $R/traffic_horse.txt; pack ;;
  horse)
    timeout 100 python3 benchmarks/profile_solve.py $H --bones 30 --device cuda:0 --out $R/profile_horse.json > $R/profile_horse.txt 2>&1; head -30 $R/profile_horse.txt; pack ;;
  first)  # where the first solve of a process loses time: modules lazy, preloaded serially, preloaded on 16 threads
    timeout 200 python3 benchmarks/first_solve.py --device cuda:0 --data $D --files horse_gallop --repeats 2 --workers 16 --out $R/first_solve 2>&1 | tail -6 | tee $R/first_solve_log.txt; pack ;;
  bounds)  # bounds [variant ...]: those of bounds.sh only
    shift; BOUNDS="$*" . benchmarks/gpu/bounds.sh; pack ;;
  tree)  # tree DIR: the 1M case (30 rounds) with the package in DIR/warpskin (an older commit's, carried): A/B on one host
    rm -rf /tmp/v_tree && mkdir -p /tmp/v_tree && cp -r $2/warpskin benchmarks /tmp/v_tree/
    (cd /tmp/v_tree && PYTHONPATH=/tmp/site:/tmp/v_tree timeout 300 python3 benchmarks/scale.py --device cuda:0 --only 1000000x1000x100 --out $R/scale_1m_tree.json 2>&1 | tail -6 | tee $R/scale_1m_tree_log.txt); pack ;;
  upload)  # upload [MIB ...]: more staging buffer sizes to time beside the default
    shift; timeout 200 python3 benchmarks/upload.py --device cuda:0 ${1:+--chunk-mib $*} --out $R/upload 2>&1 | tail -3; pack ;;
  cold)
    # Twice: the first run on a fresh machine paid ~34 s more than the second (session 13).
    for run in 1 2; do timeout 200 python3 benchmarks/cold_start.py --device cuda:0 --data $D --files horse_gallop --bones 30 --out $R/cold$run 2>&1 | tail -2 | tee -a $R/cold_log.txt; pack; done ;;
  variants)  # variants DIR ENV...: the horse's profile and clustering steps with DIR's package (an older
    # commit's, carried), then this tree plain and under each ENV (e.g. WARPSKIN_WEIGHT_LANES=8), twice, alternated
    dir=$2; shift 2
    rm -rf /tmp/v_var && mkdir -p /tmp/v_var && cp -r $dir/warpskin benchmarks /tmp/v_var/
    for run in 1 2; do
      for setting in base plain "$@"; do tree=.; env=""; [ $setting = base ] && tree=/tmp/v_var; [ $setting != base ] && [ $setting != plain ] && env=$setting
        tag=$(echo $setting | tr -c 'A-Za-z0-9_\n' '_')_$run
        (cd $tree && env $env PYTHONPATH=/tmp/site:$(pwd) timeout 100 python3 benchmarks/profile_solve.py $H --bones 30 --device cuda:0 --out $R/var_horse_$tag.json > $R/var_horse_$tag.txt 2>&1
         env $env PYTHONPATH=/tmp/site:$(pwd) timeout 60 python3 benchmarks/init_phases.py $H --bones 30 --device cuda:0 --out $R/var_init_$tag.json > $R/var_init_$tag.txt 2>&1
         env $env PYTHONPATH=/tmp/site:$(pwd) timeout 60 python3 benchmarks/warm_solve.py $H --bones 30 --device cuda:0 --repeats 7 --out $R/var_warm_$tag.json > $R/var_warm_$tag.txt 2>&1)
        echo "$tag: $(tail -1 $R/var_warm_$tag.txt)"
        echo "$tag: $(grep -E '^warm|^  round _(weight_kernel|update_transforms|sum_chunks|transform_gram)|^  init  _(frame_mom|sum_chunks|argmax|transform_gram)|^e_rms' $R/var_horse_$tag.txt | tr -s ' ' | cut -c1-90 | tr '\n' ';') $(head -1 $R/var_init_$tag.txt | grep -o 'plain.*')"; pack
      done; done ;;
  kab)  # kab DIR: per-kernel A/B, DIR's package (an older commit's, carried) against this one: the horse's
    # profile twice each, alternated, then the profiled 1M case once each (kernel ms a round beside each other)
    rm -rf /tmp/v_kab && mkdir -p /tmp/v_kab && cp -r $2/warpskin benchmarks /tmp/v_kab/
    for run in 1 2; do for tree in /tmp/v_kab .; do tag=$(basename $(cd $tree && pwd))_$run
      (cd $tree && PYTHONPATH=/tmp/site:$(pwd) timeout 100 python3 benchmarks/profile_solve.py $H --bones 30 --device cuda:0 --out $R/kab_horse_$tag.json > $R/kab_horse_$tag.txt 2>&1)
      echo "$tag: $(grep -E '^warm|^  round _(weight_kernel|update_transforms)' $R/kab_horse_$tag.txt | tr -s ' ' | tr '\n' ';')"; pack; done; done
    [ "${KAB_1M:-1}" = 0 ] && exit 0  # KAB_1M=0: the horse only
    for tree in /tmp/v_kab .; do tag=$(basename $(cd $tree && pwd))
      (cd $tree && PYTHONPATH=/tmp/site:$(pwd) timeout 150 python3 benchmarks/scale.py --device cuda:0 --profile --only 1000000x1000x100 --out $R/kab_1m_$tag.json > $R/kab_1m_$tag.txt 2>&1)
      echo "$tag 1M: $(grep -E 'solve_weights|e_rms' $R/kab_1m_$tag.txt | head -2 | cut -c1-220 | tr '\n' ';')"; pack; done ;;
  ab)  # ab DIR: whole decompose commands on cuda:0, DIR's package (an older commit's, carried) against this one, alternated
    timeout 200 python3 benchmarks/command_time.py --trees $2 . --device cuda:0 --data $D --repeats 3 --out $R/command_ab 2>&1 | tail -8 | tee $R/command_ab_log.txt; pack ;;
  stages)  # the weight solve cut short after each step (benchmarks/weight_stages.py): the horse, then 200k x 1000 x 100
    timeout 200 python3 benchmarks/weight_stages.py $H --bones 30 --device cuda:0 --out $R/stages_horse 2>&1 | tail -10 | tee $R/stages_horse_log.txt; pack
    timeout 300 python3 benchmarks/weight_stages.py 200000x1000 --bones 100 --rounds 6 --repeats 10 --device cuda:0 --out $R/stages_200k 2>&1 | tail -10 | tee $R/stages_200k_log.txt; pack ;;
  parts)  # what a round's weight solve and transform update cost on the horse, and which part (benchmarks/round_parts.py)
    timeout 100 python3 benchmarks/round_parts.py $H --bones 30 --device cuda:0 --out $R/round_parts 2>&1 | tail -8 | tee $R/round_parts_log.txt; pack ;;
  compare)
    timeout 280 python3 benchmarks/compare.py --device cuda:0 --data $D --sets horse_gallop samba --bones 30 --out $R/compare30 2>&1 | tail -8 | tee $R/compare_log.txt; pack ;;
  atsize)  # atsize [NxTxB ...] (default 50000x200x50; Dem Bones took 28.8 s there, so give a larger case time)
    shift; C=${*:-50000x200x50}; O=at_size${1:+_$(echo $C | tr ' ' _)}
    timeout ${ATIME:-100} python3 benchmarks/at_size.py --device cuda:0 --cases $C --out $R/$O 2>&1 | tail -6 | tee $R/${O}_log.txt; pack ;;
esac
