"""What one module's compile costs, with and without adjoint code: the weight solve (K=4), CPU and NVRTC.

    python benchmarks/compile_time.py --out benchmarks/results/cpu_compile_time

Each compile runs in a fresh process on an empty kernel cache
(``WARP_CACHE_PATH`` in a temporary folder): the CPU object through Warp's
usual load, and a CUDA cubin for ``--arch`` through
``wp.compile_aot_module`` (NVRTC; no GPU needed). ``adjoints`` is the
module's ``enable_backward`` option, which warpskin now turns off
(:mod:`warpskin.kernels.binaries`). Writes ``results.json`` and ``results.md``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = """
import sys, tempfile, time
import warp as wp
wp.config.quiet = True
wp.init()
from warpskin.ssdr import kernels_weights
module = kernels_weights.weight_kernel(4).module
module.options["enable_backward"] = sys.argv[1] == "1"
start = time.perf_counter()
if sys.argv[2] == "cpu":
    wp.load_module(module, device="cpu")
else:
    wp.compile_aot_module(module, arch=int(sys.argv[2]), module_dir=tempfile.mkdtemp(), use_ptx=False)
print(time.perf_counter() - start)
"""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--arch", type=int, default=90, help="the CUDA architecture of the cubin (default 90)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).parent))
    import compare
    from command_time import write_results

    rows = []
    for target in ("cpu", str(args.arch)):
        for adjoints in ("1", "0"):
            with tempfile.TemporaryDirectory() as cache:
                # This checkout's warpskin, not an installed copy.
                path = os.pathsep.join(filter(None, [str(Path(__file__).resolve().parent.parent), os.environ.get("PYTHONPATH")]))
                env = {**os.environ, "WARP_CACHE_PATH": cache, "PYTHONPATH": path}
                done = subprocess.run([sys.executable, "-c", CHILD, adjoints, target], env=env, capture_output=True,
                                      text=True, check=True)  # fmt: skip
            seconds = float(done.stdout.strip().splitlines()[-1])
            rows.append({"target": "cpu" if target == "cpu" else f"sm_{target} cubin (NVRTC)",
                         "adjoints": adjoints == "1", "seconds": seconds})  # fmt: skip
            print(f"{rows[-1]['target']}, adjoints {'on' if adjoints == '1' else 'off'}: {seconds:.2f} s", flush=True)
    command = "python benchmarks/compile_time.py " + " ".join(sys.argv[1:] if argv is None else argv)
    meta = {"command": command, "machine": compare.machine(), "rows": rows}
    title = f"Compiling the weight solve (K=4); {meta['machine']}"
    table = ["| target | adjoints | seconds |", "|---|---|---|"]
    table += [f"| {r['target']} | {'on' if r['adjoints'] else 'off'} | {r['seconds']:.2f} |" for r in rows]
    print(f"wrote {write_results(args.out, meta, title, table)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
