"""Fingerprints: what an item's result depends on, and whether it is done already.

A fingerprint is the sha256 of the input's bytes (a mesh sequence's frame
files, names and bytes, in frame order), the effective decompose options
(:meth:`warpskin.pipeline.DecomposeJob.solver_options` of the resolved job),
the device kind and the warpskin version. An item's report carries it, plus
the sha256 of the stage written; :func:`finished_report` finds an item whose
stage and report are there with the same fingerprint, so a rerun skips it.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
from pathlib import Path

from ..errors import InputError
from ..io.meshseq import MESH_EXTENSIONS


def _hash_file(digest, path: Path) -> None:
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)


def file_sha256(path: str | os.PathLike) -> str:
    """sha256 of a file's bytes (hex)."""
    digest = hashlib.sha256()
    _hash_file(digest, Path(path))
    return digest.hexdigest()


def input_sha256(source: str) -> str:
    """sha256 of what an input reads: a file's bytes, or a mesh sequence's frame files
    (names and bytes, in frame order). Layers a USD file references are not included.

    Raises:
        InputError: the input is missing (or a sequence without frames).
    """
    path = Path(source)
    if path.is_file() and path.suffix.lower() not in MESH_EXTENSIONS:
        return file_sha256(path)
    if not path.exists() and not glob.has_magic(source):
        raise InputError("file not found", source)
    from ..io.meshseq import sequence_files

    digest = hashlib.sha256()
    for file in sequence_files(source):
        digest.update(file.name.encode("utf-8", "surrogateescape") + b"\0")
        _hash_file(digest, file)
        digest.update(b"\0")
    return digest.hexdigest()


def fingerprint(source, options: dict, device: str = "cpu") -> dict:
    """What an item's result depends on; ``sha256`` is the digest to compare.

    Args:
        source: the input (file, folder or glob), or a sequence of them (takes).
        options: the effective decompose options: those of the resolved job,
            ``DecomposeJob(...).resolved().solver_options()``.
        device: ``"cpu"`` or a CUDA device; only its kind counts (any GPU gives the same result).
    """
    from .. import __version__

    record = {
        "input_sha256": input_sha256(source) if isinstance(source, str)
        else [input_sha256(s) for s in source],
        "options": {k: options[k] for k in sorted(options)},
        "device": "cuda" if str(device).startswith("cuda") else "cpu",
        "warpskin": __version__,
    }
    record["sha256"] = hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()
    return record


def finished_report(output: Path, report: Path, sha256: str) -> dict | None:
    """The report of an item already done with this fingerprint (both files there, the
    fingerprint equal, the stage the one the report was written for), else ``None``."""
    try:
        if not (output.is_file() and report.is_file()):
            return None
        data = json.loads(report.read_text())
        mark = data.get("fingerprint") or {}
        if mark.get("sha256") != sha256 or mark.get("output_sha256") != file_sha256(output):
            return None
        return data
    except (OSError, ValueError, AttributeError):
        return None
