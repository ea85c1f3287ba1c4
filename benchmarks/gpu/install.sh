# Sourced on the device machine: the parts back together into /tmp/site and /tmp/data, then
# PYTHONPATH. Uses Python's lzma where the machine has no xz.
if [ ! -d /tmp/site/warp ]; then
  if command -v xz >/dev/null; then D="xz -dc -T0"; else D="python3 -c \"import lzma,sys,shutil; shutil.copyfileobj(lzma.open(sys.stdin.buffer), sys.stdout.buffer, 1<<22)\""; fi
  cat /tmp/p/xz_* | eval $D | tar -C /tmp -xf - || { echo UNPACK FAILED; ls -la /tmp/p; exit 1; }
  mv /tmp/site312 /tmp/site && mv /tmp/pack/data /tmp/data
fi
# Bytecode, as pip writes at install (the wheels are unzipped, not installed): without it a
# machine that does not write bytecode compiles Warp's Python in every process. NO_BYTECODE=1: not.
if [ -z "${NO_BYTECODE:-}" ] && [ ! -f /tmp/site/.compiled ]; then
  python3 -m compileall -q -j 0 /tmp/site/warp /tmp/site/pxr /tmp/site/trimesh >/dev/null 2>&1; touch /tmp/site/.compiled
fi
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 OPENBLAS_NUM_THREADS=1
python3 -c "import warp, pxr, trimesh, py_dem_bones" || { echo IMPORT FAILED; exit 1; }
