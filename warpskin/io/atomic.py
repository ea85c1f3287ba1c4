"""Output paths: checked before any work, written all at once or not at all.

A run that fails (bad data, a crash, Ctrl-C) must never leave a half-written
OUT behind, nor clobber the input it reads. :func:`check_output_path` refuses
bad paths up front; :func:`atomic_output` writes to a hidden temporary file
beside OUT and renames it over OUT only when writing succeeded.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from ..errors import OutputError

#: File extensions USD can write (``.usdz`` is a read-only package for us).
USD_OUTPUT_EXTENSIONS: tuple[str, ...] = (".usd", ".usda", ".usdc")


def check_output_path(
    path: str | os.PathLike,
    inputs: Iterable[str | os.PathLike] = (),
    *,
    extensions: Iterable[str] | None = USD_OUTPUT_EXTENSIONS,
) -> Path:
    """Refuse an output path that cannot or must not be written.

    Call it before any expensive work, so that a typo costs nothing.

    Args:
        path: the output file.
        inputs: files the run reads; writing over one of them is refused.
        extensions: allowed suffixes (lower case, with the dot); ``None``
            accepts any.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        OutputError: unsupported extension, OUT is a folder or one of the
            inputs, the folder is missing or not writable.
    """
    out = Path(path)
    where = str(out)
    if extensions is not None:
        allowed = tuple(e.lower() for e in extensions)
        if out.suffix.lower() not in allowed:
            shown = out.suffix or "no extension"
            raise OutputError(f"unsupported output format '{shown}' (use {', '.join(allowed)})", where)
    if out.is_dir():
        raise OutputError("the output path is a folder", where)
    folder = out.parent  # Path("out.usdc").parent is Path("."), never empty
    if not folder.exists():
        raise OutputError(f"the output folder '{folder}' does not exist", where)
    if not folder.is_dir():
        raise OutputError(f"'{folder}' is not a folder", where)
    # Creating the temporary file and renaming it need write + search rights on the folder.
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f"the output folder '{folder}' is not writable", where)
    target = out.resolve()
    for item in inputs:
        if not item:
            continue
        source = Path(item)
        same = source.resolve() == target
        if not same and source.exists() and out.exists():
            # Hard links and other aliases that resolve() cannot see.
            same = os.path.samefile(source, out)
        if same:
            raise OutputError("the output would overwrite the input; choose another output path", where)
    return out


def temporary_path(path: str | os.PathLike) -> Path:
    """A hidden, unique sibling of ``path`` with the same extension.

    The extension is kept because USD picks the file format from it.

    Args:
        path: the final output file.

    Returns:
        e.g. ``.out.tmp-<pid>-<random>.usdc`` beside ``out.usdc``.
    """
    out = Path(path)
    return out.with_name(f".{out.stem}.tmp-{os.getpid()}-{secrets.token_hex(4)}{out.suffix}")


@contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """Write a file all at once: yield a temporary path, then rename it over ``path``.

    The body writes the temporary file; on success it replaces ``path`` with
    :func:`os.replace` (atomic on one file system, hence the same folder). On
    any exception, ``KeyboardInterrupt`` included, the temporary file is
    deleted and ``path`` is left as it was.

    Args:
        path: the final output file.

    Yields:
        The temporary path to write to.

    Raises:
        OutputError: the body wrote nothing, or the rename failed.
    """
    out = Path(path)
    tmp = temporary_path(out)
    try:
        yield tmp
        if not tmp.exists():
            raise write_failed("nothing was written", str(out))
        try:
            os.replace(tmp, out)
        except OSError as exc:
            raise write_failed(f"cannot replace the output file: {exc.strerror or exc}", str(out)) from None
    except BaseException:
        _remove_quietly(tmp)
        raise


def write_failed(message: str, where: str) -> OutputError:
    """An :class:`OutputError` for a write that failed after the work was done (disk full,
    I/O error): exit status 1, a failure during the run, unlike a path refused up front (2)."""
    error = OutputError(message, where)
    error.exit_code = 1
    return error


def _remove_quietly(path: Path) -> None:
    """Delete ``path`` if it exists; a cleanup failure must not hide the original error."""
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass
