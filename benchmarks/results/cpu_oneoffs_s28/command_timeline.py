"""Where one ``warpskin decompose`` command's seconds go outside the solve: a timeline.

    python benchmarks/results/cpu_oneoffs_s28/command_timeline.py ../shared/data/horse_gallop.usdc 3

Runs the command's own entry (``warpskin.cli.main`` with the CLI's collector thresholds, the
file helper forked as usual) in fresh processes, with marks at: the pipeline imported, Warp
imported (the first import of ``warp``'s package, and the solver's module done), Warp started,
the input received, the solver built (inside: the Warp modules loaded), the solve, the write.
Seconds from the interpreter's first line of this script; the process's own start before it is
the wall time less the last mark.
"""

import os
import subprocess
import sys
import time

CHILD = r'''
import gc, os, sys, time, importlib.abc
T0 = time.perf_counter()
marks = []
def mark(name): marks.append((name, time.perf_counter() - T0))
class Hook(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name == "warp":
            mark("import warp starts")
        return None
sys.meta_path.insert(0, Hook())
def wrap(owner, attr, name):
    f = getattr(owner, attr)
    def g(*a, **k):
        mark(name + " >"); r = f(*a, **k); mark(name + " <"); return r
    setattr(owner, attr, g)
import warpskin.cli as cli
import warpskin.pipeline as P
mark("pipeline imported")
wrap(P._Files, "loaded", "input received")
wrap(P._Files, "write", "write")
real = P._decompose
def decompose(*a, **k):
    import warpskin.ssdr.solver as S
    mark("solver imported")
    wrap(S, "preload", "Warp modules loaded")
    wrap(S.SSDRSolver, "__init__", "solver built")
    wrap(S.SSDRSolver, "solve", "solve")
    return real(*a, **k)
P._decompose = decompose
gc.set_threshold(*cli.GC_THRESHOLDS)
code = cli.main(sys.argv[1:])
mark("main returned")
sys.stderr.flush()
with open(os.environ["TIMELINE_OUT"], "w") as f:
    f.write("\n".join(f"{t:.3f} {n}" for n, t in marks))
os._exit(code)
'''


def main() -> None:
    path, repeats = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 3
    out = "/tmp/warpskin_timeline.txt"
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", CHILD, "decompose", path, "-o", "/tmp/warpskin_timeline.usdc",
                        "--bones", "30", "--quiet"], check=True, env={**os.environ, "TIMELINE_OUT": out})  # fmt: skip
        wall = time.perf_counter() - start
        print(f"wall {wall:.3f} s: " + "; ".join(open(out).read().splitlines()))


if __name__ == "__main__":
    main()
