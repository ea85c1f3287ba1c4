"""A forked helper process for a job's file work, beside the solver's start-up.

A command spends its first half second importing: Warp (~0.2 s on the 2-core VM)
and starting it, then OpenUSD (~0.1 s) and reading the stage. Imports hold the
GIL, so a thread cannot overlap them; a process can. A job forks a helper
before it imports either (:mod:`warpskin.pipeline` does, for decompose, reduce
and compress): the helper imports OpenUSD and loads the input while the job
starts Warp, sends it over a pipe, waits for the result and writes it. The job
process never imports OpenUSD (``python benchmarks/command_time.py`` measures
both ways). ``WARPSKIN_HELPER=0`` keeps all work in one process, e.g. to profile
or debug the loaders, whose work a profiler of the job would not see otherwise.

A helper is only started where forking is safe and pays: a fresh process (Warp
and OpenUSD not yet imported, no other thread running) on Linux. Messages are
pickled; an exception raised in the helper travels back and is raised again in
the job, so errors read as they would in one process. Nothing here knows of
Warp or OpenUSD.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import sys
import threading
import traceback
from typing import Any, Callable

from .errors import SolveError

#: ``WARPSKIN_HELPER=0`` (or ``off``): no helper process, every job's file work in its own process.
ENV = "WARPSKIN_HELPER"


def wanted() -> bool:
    """Whether a helper can be forked here: Linux, ``WARPSKIN_HELPER`` not off, Warp and
    OpenUSD not imported yet, and this the process's only thread (forking copies one thread:
    a lock another holds, an import's or a BLAS pool's, would never be released in the helper)."""
    if os.environ.get(ENV, "").strip().lower() in ("0", "off", "false", "no"):
        return False
    if not sys.platform.startswith("linux"):
        return False
    if "warp" in sys.modules or "pxr" in sys.modules:
        return False
    return _threads() == 1


def _threads() -> int:
    # The process's threads as the kernel counts them: a BLAS pool started by numpy counts too.
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return threading.active_count()


class Channel:
    """One end of the helper's two pipes: pickled messages in order."""

    def __init__(self, read_fd: int, write_fd: int):
        self._in = os.fdopen(read_fd, "rb")
        self._out = os.fdopen(write_fd, "wb")

    def send(self, message: Any) -> None:
        pickle.dump(message, self._out, protocol=pickle.HIGHEST_PROTOCOL)
        self._out.flush()

    def receive(self) -> Any:
        """The next message; raises EOFError when the other end has closed."""
        return pickle.load(self._in)

    def close(self) -> None:
        for f in (self._out, self._in):
            with contextlib.suppress(OSError):
                f.close()


class Helper:
    """The job's end of a forked helper running ``target(channel, *args)`` (see :func:`start`)."""

    def __init__(self, pid: int, channel: Channel):
        self.pid = pid
        self.channel = channel
        self._done = False

    def send(self, message: Any) -> None:
        """Send a message to the helper's target."""
        try:
            self.channel.send(message)
        except OSError:  # a broken pipe among them
            raise self._ended() from None

    def receive(self) -> Any:
        """The helper's next message, or the exception it raised, raised here."""
        try:
            kind, value = self.channel.receive()
        except (EOFError, OSError, pickle.UnpicklingError):
            raise self._ended() from None
        if kind == "error":
            exc, text = value
            if os.environ.get("WARPSKIN_DEBUG"):
                sys.stderr.write(text)
            raise exc
        return value

    def close(self, abort: bool = False) -> None:
        """Wait for the helper to end; ``abort``: stop it first (SIGTERM: its partial
        outputs are removed as a job's are on Ctrl-C)."""
        if self._done:
            return
        self._done = True
        if abort:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, signal.SIGTERM)
        self.channel.close()
        with contextlib.suppress(ChildProcessError):
            os.waitpid(self.pid, 0)

    def _ended(self) -> SolveError:
        # The answer is gone: the helper ended (the OOM killer, a crash in a native library).
        self._done = True
        self.channel.close()
        try:
            _, status = os.waitpid(self.pid, 0)
        except ChildProcessError:
            status = 0
        how = f"signal {os.WTERMSIG(status)}" if os.WIFSIGNALED(status) else f"status {os.waitstatus_to_exitcode(status)}"
        return SolveError(f"the process reading and writing the files ended unexpectedly ({how})")


def start(target: Callable[..., None], *args) -> Helper:
    """Fork a helper that runs ``target(channel, *args)`` and then ends; returns the job's end.

    ``target`` answers with ``channel.send(("ok", value))``; an exception it raises is sent
    as the answer instead. Call only where :func:`wanted` says so.
    """
    for stream in (sys.stdout, sys.stderr):
        if stream is not None:
            stream.flush()  # buffered text would otherwise be written twice
    to_child_r, to_child_w = os.pipe()
    to_parent_r, to_parent_w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the helper
        code = 0
        try:
            signal.signal(signal.SIGTERM, _interrupted)  # the job's abort: unwind, removing partial outputs
            os.close(to_child_w)
            os.close(to_parent_r)
            channel = Channel(to_child_r, to_parent_w)
            try:
                target(channel, *args)
            except BaseException as exc:  # noqa: BLE001 - every failure goes back to the job
                if isinstance(exc, (KeyboardInterrupt, BrokenPipeError)):
                    code = 130
                else:
                    _send_error(channel, exc)
            channel.close()
        except BaseException:  # noqa: BLE001 - the job reports it; never a second traceback here
            code = code or 1
        finally:
            os._exit(code)  # nothing of the job's interpreter is torn down twice
    os.close(to_child_r)
    os.close(to_parent_w)
    return Helper(pid, Channel(to_parent_r, to_child_w))


def _interrupted(signum, frame):
    raise KeyboardInterrupt


def _send_error(channel: Channel, exc: BaseException) -> None:
    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:  # noqa: BLE001 - one that does not travel goes back by its type and message
        exc = RuntimeError(f"{type(exc).__name__}: {exc}")
    channel.send(("error", (exc, text)))
