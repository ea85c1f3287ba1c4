"""Fuzz: whatever the input, the loaders and ``decompose`` raise nothing but
:class:`WarpskinError` and never return NaN.

Hypothesis, derandomised (the same examples on every run, no database):

* USD text layers: a valid ``.usda`` with tokens deleted, duplicated, replaced,
  inserted or truncated; plus random text;
* USD crate files: a valid ``.usdc`` with bits flipped, bytes overwritten or
  inserted, truncated;
* OBJ / PLY frames: a valid mesh's text mutated, and random OBJ-like text, as
  one frame of a sequence whose other frames are fine;
* ``decompose`` on random tiny meshes: degenerate points (duplicated,
  collinear, coplanar, coincident), tiny and huge units, static frames, NaN,
  random polygons with indices in and out of range, bone and influence
  counts around the vertex count.

Loads run under :func:`warpskin.resources.address_space_limit` (as the CLI
does): a damaged crate can otherwise claim tens of GiB.

``WARPSKIN_FUZZ_SCALE`` multiplies the example counts (default 1: about 460
examples, a few seconds after Warp's kernels are compiled).
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from warpskin.animation import MeshAnimation
from warpskin.errors import InputError, WarpskinError
from warpskin.io import load_animation, write_animation
from warpskin.resources import address_space_limit
from warpskin.ssdr import decompose

SCALE = max(1, int(os.environ.get("WARPSKIN_FUZZ_SCALE", "1")))
EXAMPLES = {"usda": 200, "usdc": 150, "obj": 120, "ply": 40, "decompose": 80, "arrays": 30}


def fuzz_settings(kind: str):
    return settings(
        max_examples=EXAMPLES[kind] * SCALE,
        derandomize=True,
        database=None,
        deadline=None,
        suppress_health_check=list(HealthCheck),
        print_blob=True,
    )


# --------------------------------------------------------------------- checks


def check_animation(anim: MeshAnimation) -> None:
    """What a loader returns is a usable animation: finite, consistent, indices in range."""
    n = anim.vertex_count
    assert n >= 1 and anim.frame_count >= 2
    assert anim.rest.shape == (n, 3) and anim.frames.shape == (anim.frame_count, n, 3)
    assert np.isfinite(anim.rest).all() and np.isfinite(anim.frames).all()
    assert np.isfinite(anim.time_codes).all() and anim.time_codes.shape == (anim.frame_count,)
    assert anim.time_codes_per_second > 0 and np.isfinite(anim.time_codes_per_second)
    assert int(anim.face_counts.sum()) == anim.face_indices.size
    if anim.face_indices.size:
        assert 0 <= anim.face_indices.min() and anim.face_indices.max() < n
    assert anim.bbox_diagonal() > 0


def load_or_input_error(path: Path, record: bool = True) -> str:
    """Load ``path``: a valid animation or an InputError; anything else fails the test."""
    try:
        with address_space_limit(1 << 30):
            anim = load_animation(path)
    except InputError as exc:
        message = str(exc)
        assert message and "\n" not in message
        if record:
            event(f"InputError: {_kind(message)}")
        return "error"
    check_animation(anim)
    if record:
        event("loaded")
    return "ok"


def _kind(message: str) -> str:
    """The message without its numbers, paths and quoted parts: a category for statistics."""
    text = re.sub(r"\(.*$|'.*?'|@.*?@|<.*?>|\d[\d.e+-]*", "", message.split(":")[0])
    return " ".join(text.split())[:40]


# ---------------------------------------------------------------- text mutation

_TOKEN = re.compile(r'\s+|"[^"\n]*"|-?\d+(?:\.\d+)?(?:e[-+]?\d+)?|[A-Za-z_][\w:.\[\]]*|.', re.S)

USD_VOCABULARY = [
    "nan", "inf", "-inf", "1e39", "-1", "0", "7", "2147483648", "-2147483649", "1e-45", "[", "]", "(", ")", "{", "}",
    ",", ":", "=", '"x"', '""', "def", "over", "class", "Mesh", "Xform", "Scope", "SkelRoot", "float3[]", "int[]",
    "point3f[]", "double3[]", "float[]", "token", "string", "uniform", "custom", "timeSamples", "points",
    "points.timeSamples", "faceVertexIndices", "faceVertexCounts", "None", "\n", "#", "\x00", "\u00e9", "\ufffd",
    "@./missing.usda@", "references", "prepend", "timeCodesPerSecond", "upAxis", '"Z"', "metersPerUnit", "-0",
    "(1, 2, 3)", "[(1, 2, 3)]", "1:", "2.5:", "-3:",
]

OBJ_VOCABULARY = [
    "v", "f", "vn", "vt", "o", "g", "s", "l", "p", "usemtl", "mtllib", "1", "2", "3", "-1", "0", "9", "1000000",
    "nan", "inf", "1e400", "-0.5", "2/3", "1//1", "1/1/1", "/", "//", "\n", " ", "#", "x", "\t", "\u00e9", "\x00",
]


def tokens_of(text: str) -> list[str]:
    return _TOKEN.findall(text)


@st.composite
def mutated_tokens(draw, tokens: list[str], vocabulary: list[str], max_edits: int = 6) -> str:
    """``tokens`` with a few edits (delete, duplicate, replace, insert, swap), maybe truncated."""
    out = list(tokens)
    for _ in range(draw(st.integers(1, max_edits))):
        if not out:
            break
        i = draw(st.integers(0, len(out) - 1))
        kind = draw(st.sampled_from(["delete", "duplicate", "replace", "insert", "swap", "copy"]))
        if kind == "delete":
            del out[i]
        elif kind == "duplicate":
            out.insert(i, out[i])
        elif kind == "replace":
            out[i] = draw(st.sampled_from(vocabulary))
        elif kind == "insert":
            out.insert(i, draw(st.sampled_from(vocabulary)))
        elif kind == "swap":
            j = draw(st.integers(0, len(out) - 1))
            out[i], out[j] = out[j], out[i]
        else:  # copy a run of tokens elsewhere (a duplicated prim, time sample, array element)
            j = draw(st.integers(0, len(out) - 1))
            out[i:i] = out[j : j + draw(st.integers(1, 12))]
    text = "".join(out)
    if draw(st.booleans()) and draw(st.booleans()):
        text = text[: draw(st.integers(0, len(text)))]
    return text


NUMBERS = ["nan", "inf", "-inf", "1e39", "-1e39", "-1", "0", "1", "5", "6", "7", "-7", "2147483648", "1e-45", "0.5"]
_NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?$")


@st.composite
def mutated_values(draw, tokens: list[str], max_edits: int = 4) -> str:
    """``tokens`` with numbers replaced and array elements dropped or repeated: the syntax mostly
    stays valid, so the values reach warpskin's reader (counts, indices, points, time codes)."""
    out = list(tokens)
    numbers = [i for i, tok in enumerate(out) if _NUMBER.match(tok)]
    for _ in range(draw(st.integers(1, max_edits))):
        i = draw(st.sampled_from(numbers))
        kind = draw(st.sampled_from(["number", "number", "drop", "repeat"]))
        if kind == "number":
            out[i] = draw(st.sampled_from(NUMBERS))
        elif kind == "drop" and out[i + 1 : i + 2] == [","]:
            out[i] = out[i + 1] = ""
        elif kind == "repeat":
            out[i] = f"{out[i]}, {out[i]}" if out[i + 1 : i + 2] == [","] else out[i]
    return "".join(out)


def random_text(vocabulary: list[str], size: int = 80):
    return st.lists(st.sampled_from(vocabulary), max_size=size).map(" ".join)


# ---------------------------------------------------------------- sample files


def _blob(frame_count: int = 3) -> MeshAnimation:
    rng = np.random.default_rng(0)
    rest = rng.normal(size=(6, 3))
    frames = rest[None] + 0.1 * rng.normal(size=(frame_count, 6, 3))
    return MeshAnimation(rest, frames, [4, 3, 3], [0, 1, 2, 3, 3, 2, 4, 4, 2, 5], np.arange(frame_count) + 1.0, name="blob")


@pytest.fixture(scope="module")
def workdir():
    with tempfile.TemporaryDirectory(prefix="warpskin-fuzz-") as folder:
        yield Path(folder)


@pytest.fixture(scope="module")
def usda_tokens(workdir):
    path = write_animation(_blob(), workdir / "base.usda")
    assert load_or_input_error(path, record=False) == "ok"
    return tokens_of(path.read_text())


@pytest.fixture(scope="module")
def usdc_bytes(workdir):
    path = write_animation(_blob(), workdir / "base.usdc")
    assert load_or_input_error(path, record=False) == "ok"
    return path.read_bytes()


CUBE_OBJ = (
    "# a cube with quads and a triangle fan\n"
    "v -1 -1 -1\nv 1 -1 -1\nv 1 1 -1\nv -1 1 -1\nv -1 -1 1\nv 1 -1 1\nv 1 1 1\nv -1 1 1\n"
    "vn 0 0 1\nvt 0 0\nvt 1 0\n"
    "o cube\ng sides\n"
    "f 1 2 3 4\nf 5/1 6/2 7/1 8/2\nf 1//1 2//1 6//1 5//1\nf 2 3 7\nf 2 7 6\nf 3 4 8 7\nf 4 1 5 8\n"
)


def write_sequence(folder: Path, middle: str, suffix: str = ".obj", base: str = CUBE_OBJ) -> Path:
    """frame0 (valid), frame1 = ``middle``, frame2 (valid, moved) in a fresh folder."""
    folder.mkdir()
    (folder / f"frame0{suffix}").write_text(base)
    (folder / f"frame1{suffix}").write_bytes(middle.encode("utf-8", errors="surrogateescape"))
    moved = re.sub(r"^v (\S+)", lambda m: f"v {float(m.group(1)) + 0.5:g}", base, flags=re.M)
    (folder / f"frame2{suffix}").write_text(moved)
    return folder


class Counter:
    """A fresh path per example (hypothesis runs many in one test)."""

    def __init__(self):
        self.count = 0

    def next(self, folder: Path, name: str) -> Path:
        self.count += 1
        return folder / f"{self.count:05d}-{name}"


_paths = Counter()


# ----------------------------------------------------------------- USD layers


@fuzz_settings("usda")
@given(data=st.data())
def test_fuzz_usda_layers(workdir, usda_tokens, data):
    kind = data.draw(st.integers(0, 9))
    if kind == 0:
        text = data.draw(random_text(USD_VOCABULARY), label="random text")
        text = ("#usda 1.0\n" if data.draw(st.booleans()) else "") + text
    elif kind <= 4:
        text = data.draw(mutated_values(usda_tokens), label="mutated values")
    else:
        text = data.draw(mutated_tokens(usda_tokens, USD_VOCABULARY), label="mutated layer")
    path = _paths.next(workdir, "layer.usda")
    path.write_bytes(text.encode("utf-8", errors="surrogateescape"))
    load_or_input_error(path)


@fuzz_settings("usdc")
@given(data=st.data())
def test_fuzz_usdc_files(workdir, usdc_bytes, data):
    raw = bytearray(usdc_bytes)
    for _ in range(data.draw(st.integers(1, 4))):
        kind = data.draw(st.sampled_from(["flip", "overwrite", "insert", "truncate", "zero"]))
        i = data.draw(st.integers(0, max(len(raw) - 1, 0)))
        if kind == "flip" and raw:
            raw[i] ^= 1 << data.draw(st.integers(0, 7))
        elif kind == "overwrite":
            chunk = data.draw(st.binary(min_size=1, max_size=8))
            raw[i : i + len(chunk)] = chunk
        elif kind == "insert":
            raw[i:i] = data.draw(st.binary(min_size=1, max_size=16))
        elif kind == "zero":
            raw[i : i + 8] = bytes(len(raw[i : i + 8]))
        else:
            del raw[i:]
    path = _paths.next(workdir, "crate.usdc")
    path.write_bytes(bytes(raw))
    load_or_input_error(path)


# --------------------------------------------------------------- mesh frames


@fuzz_settings("obj")
@given(data=st.data())
def test_fuzz_obj_sequences(workdir, data):
    if data.draw(st.integers(0, 4)) == 0:
        middle = data.draw(random_text(OBJ_VOCABULARY, 120), label="random OBJ text")
    else:
        middle = data.draw(mutated_tokens(tokens_of(CUBE_OBJ), OBJ_VOCABULARY), label="mutated OBJ")
    load_or_input_error(write_sequence(_paths.next(workdir, "objseq"), middle))


PLY = (
    "ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\n"
    "element face 3\nproperty list uchar int vertex_indices\nend_header\n"
    "0 0 0\n1 0 0\n1 1 0\n0 1 0\n0.5 0.5 1\n4 0 1 2 3\n3 0 1 4\n3 2 3 4\n"
)


@fuzz_settings("ply")
@given(data=st.data())
def test_fuzz_ply_sequences(workdir, data):
    middle = data.draw(mutated_tokens(tokens_of(PLY), OBJ_VOCABULARY + ["element", "property", "end_header",
                                                                        "vertex", "face", "list", "uchar"]))
    load_or_input_error(write_sequence(_paths.next(workdir, "plyseq"), middle, suffix=".ply", base=PLY))


# ----------------------------------------------------------------- decompose


@st.composite
def tiny_animations(draw):
    """A tiny, often degenerate, sometimes broken animation and the options to decompose it with."""
    n = draw(st.integers(1, 10)) if draw(st.integers(0, 9)) == 0 else draw(st.integers(2, 10))
    t = draw(st.integers(2, 4))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    shape = draw(st.sampled_from(["random", "duplicated", "collinear", "coplanar", "coincident", "grid"]))
    rest = rng.normal(size=(n, 3))
    if shape == "duplicated":
        rest = rest[rng.integers(0, max(1, n // 2 + 1), size=n)]
    elif shape == "collinear":
        rest = np.outer(rng.normal(size=n), [1.0, 2.0, -0.5])
    elif shape == "coplanar":
        rest[:, 2] = 0.0
    elif shape == "coincident":
        rest[:] = rest[0]
        rest[-1] += draw(st.sampled_from([0.0, 1e-6, 1.0]))
    elif shape == "grid":
        rest = np.stack(np.meshgrid(np.arange(n), [0.0], [0.0], indexing="ij"), -1).reshape(-1, 3)
    rest *= 10.0 ** draw(st.integers(-4, 4))
    rest += draw(st.sampled_from([0.0, 1e3, -1e5]))
    motion = draw(st.sampled_from(["static", "noise", "rigid", "scaled"]))
    frames = np.repeat(rest[None], t, axis=0)
    size = np.ptp(rest, axis=0).max() if n > 1 else 1.0
    if motion == "noise":
        frames = frames + 0.1 * size * rng.normal(size=frames.shape)
    elif motion == "rigid":
        frames = frames + size * rng.normal(size=(t, 1, 3))
    elif motion == "scaled":
        frames = frames * (1.0 + 0.1 * np.arange(t))[:, None, None]
    if draw(st.integers(0, 9)) == 0:
        frames[draw(st.integers(0, t - 1)), draw(st.integers(0, n - 1)), 0] = draw(st.sampled_from([np.nan, np.inf]))
    bad_faces = draw(st.integers(0, 3)) == 0  # a quarter of the meshes may index out of range
    low, high = (-1, n) if bad_faces else (0, n - 1)
    polys = draw(st.lists(st.lists(st.integers(low, high), min_size=3, max_size=5), max_size=6))
    options = dict(
        bones=draw(st.integers(1, n + 1)),
        max_influences=draw(st.integers(1, 4)),
        iterations=draw(st.integers(1, 3)),
        seed=draw(st.integers(0, 3)),
    )
    anim = MeshAnimation(rest, frames, [len(p) for p in polys], [i for p in polys for i in p], np.arange(float(t)))
    return anim, options


@fuzz_settings("decompose")
@given(case=tiny_animations())
def test_fuzz_decompose_tiny_meshes(case):
    anim, options = case
    try:
        result = decompose(anim, **options)
    except WarpskinError as exc:
        assert str(exc)
        event(f"{type(exc).__name__}: {_kind(str(exc))}")
        return
    event("decomposed")
    skin = result.skinning
    k = min(options["max_influences"], options["bones"])
    assert skin.weights.shape == (anim.vertex_count, k) and skin.transforms.shape[1] == options["bones"]
    assert np.isfinite(skin.weights).all() and np.isfinite(skin.transforms).all()
    assert (skin.weights >= 0).all()
    np.testing.assert_allclose(skin.weights.sum(axis=1), 1.0, atol=1e-9)
    used = skin.indices[skin.weights > 0]
    assert used.size == 0 or (used.min() >= 0 and used.max() < options["bones"])
    for key in ("e_rms", "max_error"):
        assert np.isfinite(getattr(result.report, key)), key
    assert np.isfinite(result.report.frame_e_rms).all()


@fuzz_settings("arrays")
@given(
    n=st.integers(0, 4), m=st.integers(0, 4), t=st.integers(0, 3), width=st.sampled_from([2, 3, 4]),
    codes=st.integers(0, 4), rate=st.sampled_from([24.0, 0.0, -1.0, float("nan"), float("inf")]),
)
def test_fuzz_malformed_animation_arrays(n, m, t, width, codes, rate):
    # Shapes that do not agree reach validate() (the first thing decompose does) as InputError.
    rng = np.random.default_rng(n * 100 + m * 10 + t)
    anim = MeshAnimation(rng.normal(size=(n, 3)), rng.normal(size=(t, m, width)), [3], [0, 1, 2],
                         np.arange(float(codes)), time_codes_per_second=rate)
    try:
        anim.validate()
    except InputError:
        with pytest.raises(InputError):
            decompose(anim, bones=1, iterations=1)
        return
    check_animation(anim)
