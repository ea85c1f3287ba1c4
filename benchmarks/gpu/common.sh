# Sourced by the run_*.sh scripts on the device machine (from the repository root): the
# package unpacked, $R for results, pack (results into $OUT/results.tgz), T (seconds between
# two date stamps), D / H (the shared data, the horse), and the machine's description.
. benchmarks/gpu/install.sh
R=/tmp/res; mkdir -p $R
pack() { tar -czf $OUT/results.tgz -C $R . ; }
T() { awk "BEGIN{print $2-$1}"; }
D=/tmp/data; H=$D/horse_gallop.usdc
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv; nproc; lscpu | grep "Model name"; python3 -c "import sys, warp; print('warp', warp.__version__, 'dont_write_bytecode', sys.flags.dont_write_bytecode)"; ls /tmp/site/warp/_src/__pycache__ 2>/dev/null | wc -l; } > $R/machine.txt 2>&1; cat $R/machine.txt; pack
