# The last minutes of device time: the CUDA tests, then graphs + levels on; packed after each step.
cd "$(dirname "$0")/../.."
. benchmarks/gpu/common.sh
timeout 90 python3 -m pytest -q -p no:cacheprovider tests/test_kernels.py tests/test_weights.py tests/test_ssdr.py tests/test_graphs.py tests/test_rebalance.py tests/test_transforms.py -k cuda 2>&1 | tail -20 > $R/cuda_tests.txt; tail -3 $R/cuda_tests.txt; pack
WARPSKIN_GRAPHS=1 WARPSKIN_TRANSFORM_SCHEDULE=levels timeout 45 python3 -m pytest -q -p no:cacheprovider tests/test_graphs.py tests/test_rebalance.py -k cuda 2>&1 | tail -15 > $R/cuda_tests_on.txt; tail -3 $R/cuda_tests_on.txt; pack
