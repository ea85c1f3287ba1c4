"""A command's wall time and peak memory, measured so that the caller's size does not leak in.

Linux keeps a process's peak RSS (``ru_maxrss``) across ``exec``, and Python's ``subprocess``
starts children by ``vfork``: a command started from a large benchmark process reports that
process's peak, not its own (a ``python -c pass`` started from a 600 MiB parent reported
629 MiB). So the command is started by a small wrapper process instead, which times it and
reads its peak from ``wait4`` (the command and the children it waited for, e.g. warpskin's
helper process). A worker that measures itself reads ``VmHWM`` (this process image's own
peak) rather than ``ru_maxrss``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

# Run as `python -I -S -c WRAPPER OUT CMD...`: its own memory is a bare interpreter's.
WRAPPER = r"""
import json, os, subprocess, sys, time
start = time.perf_counter()
proc = subprocess.Popen(sys.argv[2:])
_, status, usage = os.wait4(proc.pid, 0)
wall = time.perf_counter() - start
with open(sys.argv[1], "w") as f:
    json.dump({"wall": wall, "peak_mib": usage.ru_maxrss / 1024.0, "rc": os.waitstatus_to_exitcode(status)}, f)
"""


def run_measured(cmd: list[str], **popen) -> tuple[float, float, int]:
    """Run ``cmd`` (``popen``: stdout, stderr, env, cwd for :class:`subprocess.Popen`);
    returns (its wall seconds, its peak RSS in MiB, its exit status)."""
    with tempfile.TemporaryDirectory() as tmp:
        result = os.path.join(tmp, "measured.json")
        code = subprocess.run([sys.executable, "-I", "-S", "-c", WRAPPER, result, *cmd], **popen).returncode
        if not os.path.exists(result):
            return 0.0, 0.0, code or 1
        with open(result) as f:
            r = json.load(f)
    return r["wall"], r["peak_mib"], r["rc"]


def own_peak_mib() -> float:
    """This process's peak RSS in MiB since it started its program (``VmHWM``; ``ru_maxrss`` elsewhere)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
