# Short GPU call: run_step.sh's four steps in one call (CUDA tests, default then graphs+levels
# on; graphs A/B on the horse; the 1M case; cold start), results packed after each.
cd "$(dirname "$0")/../.."
for step in tests graphs scale cold; do bash benchmarks/gpu/run_step.sh $step; done
