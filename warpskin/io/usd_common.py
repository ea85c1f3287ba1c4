"""Small pxr helpers shared by the USD reader and writer.

Matrices: warpskin uses column vectors (``p' = M @ [p; 1]``, see
:mod:`warpskin.model`); Gf matrices act on row vectors (``p' = [p, 1] @ G``),
so ``G = M.T`` at every boundary, handled by :func:`to_gf` / :func:`from_gf`
(and :func:`apply_gf` for one Gf matrix on points).

Vt builders (:func:`int_array`, :func:`float_array`, :func:`vec3f`,
:func:`extent`) take numpy in any dtype and give the array type USD stores.
:func:`tf_message` turns a ``Tf.ErrorException`` into one readable line.
"""

from __future__ import annotations

import re

import numpy as np
from pxr import Gf, Vt


def to_gf(matrices: np.ndarray) -> Vt.Matrix4dArray:
    """Column-convention matrices [M, 4, 4] to a row-convention Vt.Matrix4dArray."""
    return Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(np.swapaxes(matrices, -1, -2), dtype=np.float64))


def from_gf(matrices: Vt.Matrix4dArray) -> np.ndarray:
    """A row-convention Vt.Matrix4dArray to column-convention matrices [M, 4, 4]."""
    return np.swapaxes(np.asarray(matrices, dtype=np.float64).reshape(-1, 4, 4), -1, -2)


def apply_gf(matrix: Gf.Matrix4d, local: np.ndarray) -> np.ndarray:
    """Points [N, 3] times a row-vector Gf matrix, in float64."""
    m = np.array(matrix, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):  # NaN/inf points are refused by validate()
        return local.astype(np.float64) @ m[:3, :3] + m[3, :3]


def int_array(values: np.ndarray) -> Vt.IntArray:
    """Integers as a flat Vt.IntArray (USD face and joint indices are int32)."""
    return Vt.IntArray.FromNumpy(np.ascontiguousarray(values, dtype=np.int32).reshape(-1))


def float_array(values: np.ndarray) -> Vt.FloatArray:
    """Numbers as a flat Vt.FloatArray (USD weights are float32)."""
    return Vt.FloatArray.FromNumpy(np.ascontiguousarray(values, dtype=np.float32).reshape(-1))


def vec3f(points: np.ndarray) -> Vt.Vec3fArray:
    """Points [N, 3] as a Vt.Vec3fArray (USD points are float32)."""
    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3))


def extent(points: np.ndarray) -> Vt.Vec3fArray:
    """Axis-aligned bounds [(min), (max)] of points [N, 3]."""
    if points.shape[0] == 0:
        return Vt.Vec3fArray(2)
    return Vt.Vec3fArray.FromNumpy(np.stack([points.min(axis=0), points.max(axis=0)]).astype(np.float32))


_TF_MESSAGE = re.compile(r":\s*'(.*)'\s*$")


def tf_message(exc: Exception) -> str:
    """The first, most specific message of a pxr ``Tf.ErrorException``, on one line.

    A damaged text file can put bytes that are not UTF-8 into pxr's messages,
    and then even ``str(exc)`` raises: such messages are skipped.
    """
    for error in getattr(exc, "args", ()):
        try:
            text = str(error.commentary)
        except (AttributeError, UnicodeError):
            continue
        if text.strip():
            return one_line(text)
    try:
        full = str(exc)
    except UnicodeError:
        return "the file holds bytes that are not valid UTF-8 text"
    for line in full.splitlines():
        found = _TF_MESSAGE.search(line)
        if found:
            return one_line(found.group(1))
    return one_line(full) or type(exc).__name__


def one_line(text: str) -> str:
    """``text`` on one line of printable characters (file contents can end up in messages)."""
    text = "".join(c if c.isprintable() else "?" for c in " ".join(text.split()))
    if "bad_alloc" in text:
        text += " (out of memory: the file may be damaged and claim huge arrays)"
    return text
