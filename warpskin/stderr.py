"""Keeping stderr to the one error line the CLI promises."""

from __future__ import annotations

import contextlib
import os
import sys


@contextlib.contextmanager
def silenced_stderr(enabled: bool = True):
    """Send what is written to fd 2 inside the block to /dev/null.

    Native libraries print there directly (Warp's "no CUDA driver" notice on
    CPU hosts, OpenUSD's warnings about a damaged file), and so may Python
    code; ``--debug`` turns this off. The run's own error line is printed
    after the block.
    """
    if not enabled:
        yield
        return
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null, contextlib.redirect_stderr(null):
            os.dup2(null.fileno(), 2)
            yield
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)
