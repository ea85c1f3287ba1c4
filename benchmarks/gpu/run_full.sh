# One GPU call, in order of need: every CUDA test, graphs A/B, cold start, real sequences
# against Dem Bones, the 1M case, at size (run_step.sh's steps, results packed after each).
cd "$(dirname "$0")/../.."
for step in suite graphs cold compare scale atsize; do bash benchmarks/gpu/run_step.sh $step; done
