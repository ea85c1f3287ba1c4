"""The helper process that loads and writes a job's files while the job starts Warp."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from warpskin import helper

ROOT = Path(__file__).resolve().parent.parent
TUBE = ROOT / "usd_samples" / "tube.usdc"
FAST = ["--bones", "4", "--max-influences", "2", "--iterations", "4", "--quiet"]

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the helper forks on Linux only")


def fresh_python(script: str, **env_extra: str) -> subprocess.CompletedProcess:
    """``script`` in a new interpreter (forking this test process would copy its threads), with
    numpy's BLAS on one thread as the command line has it (a BLAS pool's threads keep the helper off)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", **env_extra)  # fmt: skip
    env.pop("WARPSKIN_DEBUG", None)
    return subprocess.run([sys.executable, "-c", textwrap.dedent(script)], capture_output=True, text=True, env=env,
                          timeout=300, cwd=ROOT)  # fmt: skip


def run_module(*args: str, **env_extra: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, **env_extra)
    env.pop("WARPSKIN_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "warpskin", *args], capture_output=True, text=True, env=env,
                          timeout=300, cwd=ROOT)  # fmt: skip


def test_messages_and_errors_cross_between_the_processes():
    done = fresh_python(
        """
        import os, signal
        import numpy as np
        from warpskin import helper
        from warpskin.errors import InputError, SolveError

        def echo(channel):
            value = channel.receive()
            channel.send(("ok", value * 2))

        h = helper.start(echo)
        h.send(np.arange(5.0))
        assert (h.receive() == np.arange(5.0) * 2).all()
        h.close()

        def refuse(channel):
            raise InputError("no animated mesh", "in.usda")

        h = helper.start(refuse)
        try:
            h.receive()
        except InputError as exc:
            assert str(exc) == "no animated mesh (in.usda)" and exc.exit_code == 2, exc
        else:
            raise AssertionError("no error")
        h.close()

        class Odd(Exception):
            def __init__(self, a, b):
                super().__init__(a)

        def odd(channel):
            raise Odd("cannot be rebuilt", 1)

        h = helper.start(odd)
        try:
            h.receive()
        except RuntimeError as exc:
            assert "Odd: cannot be rebuilt" in str(exc), exc
        h.close()

        def crash(channel):
            os.kill(os.getpid(), signal.SIGKILL)

        h = helper.start(crash)
        try:
            h.receive()
        except SolveError as exc:
            assert "ended unexpectedly (signal 9)" in str(exc), exc
        else:
            raise AssertionError("no error")

        def wait(channel):
            channel.receive()

        h = helper.start(wait)
        h.close(abort=True)  # returns once the helper is gone
        try:
            os.waitpid(h.pid, os.WNOHANG)
            raise AssertionError("the helper is still a child")
        except ChildProcessError:
            pass
        print("OK")
        """
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "OK"
    assert done.stderr == ""


def test_no_helper_beside_other_threads():
    done = fresh_python(
        """
        import threading
        from warpskin import helper
        assert helper.wanted()
        stop = threading.Event()
        worker = threading.Thread(target=stop.wait)
        worker.start()
        assert not helper.wanted()
        stop.set()
        worker.join()
        print("OK")
        """
    )
    assert done.returncode == 0 and done.stdout.strip() == "OK", done.stderr


def test_no_helper_once_warp_is_imported():
    import warp  # noqa: F401  (this test process: forking it would copy a started Warp)

    assert not helper.wanted()


def test_the_helper_does_the_usd_work_and_writes_the_same_rig(tmp_path):
    # The job process of a fresh interpreter never imports OpenUSD with the helper; without
    # it, it does. Both write the same stage, byte for byte.
    script = f"""
        import sys
        from warpskin.pipeline import DecomposeJob, decompose_file
        report = decompose_file(DecomposeJob(input={str(TUBE)!r}, output=sys.argv[-1], bones=4, max_influences=2,
                                             iterations=4))
        print(report.e_rms, "pxr" in sys.modules)
        """
    outs = {}
    for flag in ("1", "0"):
        out = tmp_path / f"rig_{flag}.usda"
        done = fresh_python(script.replace("sys.argv[-1]", repr(str(out))), WARPSKIN_HELPER=flag)
        assert done.returncode == 0, done.stderr
        e_rms, pxr_here = done.stdout.split()
        assert pxr_here == ("False" if flag == "1" else "True")
        outs[flag] = (float(e_rms), out.read_text())
    assert outs["1"] == outs["0"]


def test_the_command_with_its_progress_bar_still_forks_the_helper(tmp_path):
    # Without --quiet the command makes a tqdm bar (disabled off a terminal), and tqdm's first
    # bar starts a monitor thread, which kept the helper off: the job imported OpenUSD itself.
    out = tmp_path / "rig.usda"
    done = fresh_python(f"""
        import sys
        from warpskin import cli
        code = cli.main(["decompose", {str(TUBE)!r}, "-o", {str(out)!r}, "--bones", "4", "--max-influences", "2",
                         "--iterations", "4"])
        print(code, "pxr" in sys.modules)
        """)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[-2:] == ["0", "False"], (done.stdout, done.stderr)
    assert out.exists()


def test_input_errors_come_back_as_one_line(tmp_path):
    bad = tmp_path / "broken.usda"
    bad.write_text("#usda 1.0\n(\n  this is not usd\n")
    for args, expected in (
        ([str(TUBE), "--mesh", "/Nope"], "/Nope"),
        ([str(bad)], "broken.usda"),
    ):
        out = tmp_path / "rig.usda"
        done = run_module("decompose", *args, "-o", str(out), *FAST, WARPSKIN_HELPER="1")
        assert done.returncode == 2, done.stderr
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("warpskin: error:") and expected in lines[0], done.stderr
        assert done.stdout == ""
        assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.usda"]


def test_reduce_and_compress_write_the_same_with_and_without_the_helper(tmp_path):
    rig = tmp_path / "rig.usda"
    done = run_module("decompose", str(TUBE), "-o", str(rig), *FAST)
    assert done.returncode == 0, done.stderr
    for command, options in (("reduce", ["--max-influences", "1"]), ("compress", ["--virtual-bones", "2"])):
        written = {}
        for flag in ("1", "0"):
            out = tmp_path / f"{command}_{flag}.usda"
            done = run_module(command, str(rig), "-o", str(out), *options, "--quiet", WARPSKIN_HELPER=flag)
            assert done.returncode == 0, done.stderr
            written[flag] = out.read_text()
        assert written["1"] == written["0"], command
    done = fresh_python(f"""
        import sys
        from warpskin.pipeline import ReduceJob, reduce_file
        reduce_file(ReduceJob(input={str(rig)!r}, output={str(tmp_path / "again.usda")!r}, max_influences=1))
        print("pxr" in sys.modules)
        """, WARPSKIN_HELPER="1")  # fmt: skip
    assert done.returncode == 0 and done.stdout.split() == ["False"], (done.stdout, done.stderr)
    missing = run_module("reduce", str(tmp_path / "rig.usda"), "-o", str(tmp_path / "r.usda"), "--max-influences", "1",
                         "--mesh", "/Nope", "--quiet", WARPSKIN_HELPER="1")  # fmt: skip
    assert missing.returncode == 2 and missing.stderr.count("\n") == 1 and "/Nope" in missing.stderr, missing.stderr
    assert not (tmp_path / "r.usda").exists()


SLOW_LOAD = textwrap.dedent(
    """
    import os, sys, time
    import warpskin.pipeline as pipeline
    real_load = pipeline._load
    def slow_load(*args, **kwargs):
        print("LOADING", os.getpid(), flush=True)  # in the helper (forked after this patch)
        time.sleep(120)
        return real_load(*args, **kwargs)
    pipeline._load = slow_load
    from warpskin.cli import main
    sys.exit(main(sys.argv[1:]))
    """
)


def test_a_signal_while_the_helper_loads_stops_both(tmp_path):
    import signal

    out = tmp_path / "rig.usda"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")  # as the command line has them
    env.pop("WARPSKIN_DEBUG", None)
    proc = subprocess.Popen([sys.executable, "-c", SLOW_LOAD, "decompose", str(TUBE), "-o", str(out), *FAST],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=ROOT)  # fmt: skip
    try:
        line = proc.stdout.readline().decode()
        assert line.startswith("LOADING"), (line, proc.stderr.read().decode() if proc.poll() is not None else "")
        helper_pid = int(line.split()[1])
        assert helper_pid != proc.pid
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143
    assert err.decode().strip() == "warpskin: interrupted; no output written"
    with pytest.raises(ProcessLookupError):  # stopped and reaped by the job before it left
        os.kill(helper_pid, 0)
    assert list(tmp_path.iterdir()) == []
