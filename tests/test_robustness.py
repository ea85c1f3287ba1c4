"""Issue 6: warpskin runs unattended on thousands of files, so it fails clearly and
never corrupts or half-writes anything.

Contract checked here (cases not already covered by test_cli / test_io_usd /
test_meshseq / test_ssdr):

* bad input or options: one line ``warpskin: error: <what> (<file or prim>)`` on
  stderr, exit status 2, nothing written, the input untouched;
* failures during the run (memory, solver, the final write): the same line, exit 1;
* legal but awkward meshes decompose to finite, valid rigs;
* OUT is written through a hidden temporary file and a rename; bad output paths
  are refused before any work; Ctrl-C / SIGTERM leave no file behind;
* the memory a run needs is estimated and checked before anything is allocated;
* no NaN reaches a file; the same seed gives the same file.
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import os
import pty
import select
import shutil
import signal
import struct
import subprocess
import sys
import termios
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import warp as wp
from pxr import Sdf, Usd, UsdGeom, Vt

import warpskin
import warpskin.device
import warpskin.io
import warpskin.io.atomic as atomic_io
import warpskin.resources as resources
import warpskin.ssdr as ssdr
import warpskin.ssdr.solver as ssdr_solver
from warpskin import cli, synthetic
from warpskin.animation import MeshAnimation
from warpskin.errors import InputError, OutputError, SolveError, WarpskinError
from warpskin.io import load_animation, load_skinned, write_animation, write_usd
from warpskin.io import validation_errors
from warpskin.model import Skinning
from warpskin.resources import MemoryEstimate, check_memory
from warpskin.ssdr.memory import estimate_decompose_memory

ROOT = Path(__file__).resolve().parents[1]
TUBE = ROOT / "usd_samples" / "tube.usdc"
CREATURE = ROOT / "usd_samples" / "creature.usdc"
FAST = ["--bones", "4", "--max-influences", "2", "--iterations", "4", "--quiet"]

# A quad and two triangles over six points.
COUNTS = [4, 3, 3]
INDICES = [0, 1, 2, 3, 3, 2, 4, 4, 2, 5]


# --------------------------------------------------------------------- helpers


def listing(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def one_error_line(err: str) -> str:
    """The single line a failed run prints (what a terminal shows: text after the last CR)."""
    shown = [line.rsplit("\r", 1)[-1].strip() for line in err.split("\n")]
    shown = [line for line in shown if line]
    assert len(shown) == 1, f"expected one stderr line, got: {err!r}"
    assert shown[0].startswith("warpskin: error: "), shown[0]
    assert "Traceback" not in err
    return shown[0]


def run_cli(argv: list[str], capfd) -> tuple[int, str, str]:
    rc = cli.main([str(a) for a in argv])
    captured = capfd.readouterr()
    return rc, captured.out, captured.err


def moving_points(count: int = 6, frames: int = 3, seed: int = 0) -> dict[float, np.ndarray]:
    rng = np.random.default_rng(seed)
    rest = rng.normal(size=(count, 3))
    return {float(t + 1): rest + 0.1 * rng.normal(size=(count, 3)) for t in range(frames)}


def author_stage(
    path: Path,
    meshes: dict[str, dict[float, np.ndarray]] | None = None,
    *,
    counts=COUNTS,
    indices=INDICES,
    static: dict[str, np.ndarray] | None = None,
    rate: float | None = None,
) -> Path:
    """A stage with animated meshes (prim path -> {time: points}) and static ones."""
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.Xform.Define(stage, "/root")
    for prim_path, samples in (meshes or {}).items():
        mesh = UsdGeom.Mesh.Define(stage, prim_path)
        mesh.CreateFaceVertexCountsAttr(list(counts))
        mesh.CreateFaceVertexIndicesAttr(list(indices))
        attr = mesh.CreatePointsAttr()
        for time_code, points in samples.items():
            attr.Set(Vt.Vec3fArray.FromNumpy(np.asarray(points, np.float32)), Usd.TimeCode(time_code))
    for prim_path, points in (static or {}).items():
        mesh = UsdGeom.Mesh.Define(stage, prim_path)
        mesh.CreateFaceVertexCountsAttr(list(counts))
        mesh.CreateFaceVertexIndicesAttr(list(indices))
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(points, np.float32)))
    if rate is not None:
        stage.SetTimeCodesPerSecond(rate)
    stage.GetRootLayer().Export(str(path))
    return path


def obj_text(points: np.ndarray, faces) -> str:
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in points]
    lines += ["f " + " ".join(str(i + 1) for i in face) for face in faces]
    return "\n".join(lines) + "\n"


TETRA = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
TETRA_FACES = [[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]]


def obj_sequence(folder: Path, frames: list[tuple[np.ndarray, list]]) -> Path:
    folder.mkdir()
    for i, (points, faces) in enumerate(frames):
        (folder / f"frame{i}.obj").write_text(obj_text(points, faces))
    return folder


# ---------------------------------------------------- input errors: exit 2


def _input_cases() -> dict:
    """name -> builder(tmp_path) returning (input path, extra options, expected message, names the input)."""
    blob = moving_points()

    def usd(tmp, **kw):
        return author_stage(tmp / "in.usda", **kw)

    def with_frame(index, change):
        samples = {t: p.copy() for t, p in blob.items()}
        key = sorted(samples)[index]
        samples[key] = change(samples[key])
        return samples

    def nan_at(points):
        points[2, 1] = np.nan
        return points

    def inf_at(points):
        points[0, 0] = np.inf
        return points

    def text(name, content: str | bytes):
        def build(tmp):
            path = tmp / name
            path.write_bytes(content if isinstance(content, bytes) else content.encode())
            return path

        return build

    def non_utf8(tmp):
        path = tmp / "in.usda"
        good = author_stage(tmp / "good.usda", {"/root/mesh": blob}).read_bytes()
        path.write_bytes(good.replace(b'"root"', b'"r\xe4\xffoot"') if b'"root"' in good else good + b"\xff\xfe")
        (tmp / "good.usda").unlink()
        return path

    def changing_topology(tmp):
        path = usd(tmp, meshes={"/root/mesh": blob})
        stage = Usd.Stage.Open(str(path))
        attr = UsdGeom.Mesh(stage.GetPrimAtPath("/root/mesh")).GetFaceVertexIndicesAttr()
        attr.Set(INDICES, Usd.TimeCode(1.0))
        attr.Set(list(reversed(INDICES)), Usd.TimeCode(2.0))
        stage.GetRootLayer().Save()
        return path

    def flat_points(tmp):
        # Flat floats where 3D points belong (18 numbers would reshape into 6 wrong points).
        path = tmp / "in.usda"
        flat = ", ".join(["0.5"] * 18)
        path.write_text(
            '#usda 1.0\ndef Mesh "mesh"\n{\n    int[] faceVertexCounts = [4, 3, 3]\n'
            "    int[] faceVertexIndices = [0, 1, 2, 3, 3, 2, 4, 4, 2, 5]\n"
            f"    float[] points.timeSamples = {{ 1: [{flat}], 2: [{flat}] }}\n}}\n"
        )
        return path

    def seq(frames):
        return lambda tmp: obj_sequence(tmp / "seq", frames)

    moved = TETRA + [0.5, 0.0, 0.0]
    return {
        # files that are not animations
        "empty USD file": (text("in.usda", b""), [], "the file is empty", True),
        "empty OBJ file": (text("frame0.obj", b""), [], "frame0.obj", True),
        "text file": (text("notes.txt", "hello\n"), [], "unsupported input '.txt'", True),
        "random bytes as usdc": (text("in.usdc", bytes(range(256)) * 8), [], "not a readable USD file", True),
        "usda with bytes that are not UTF-8": (non_utf8, [], "not a readable USD file", True),
        "garbage OBJ": (text("frame0.obj", "this is not a mesh\n"), [], "frame0.obj", True),
        "folder without meshes": (lambda tmp: (tmp / "empty").mkdir() or tmp / "empty", [], "no OBJ/PLY/OFF files", True),
        # stages without a usable animated mesh
        "stage with no mesh": (lambda tmp: usd(tmp), [], "no animated mesh", True),
        "mesh without time samples": (lambda tmp: usd(tmp, static={"/root/mesh": blob[1.0]}), [], "no animated mesh", True),
        "one time sample": (lambda tmp: usd(tmp, meshes={"/root/mesh": {1.0: blob[1.0]}}), [], "1 time sample", True),
        # several animated meshes are decomposed together (test_production.py), under one SkelRoot
        "animated meshes with no common parent": (
            lambda tmp: usd(tmp, meshes={"/a/mesh": blob, "/b/mesh": blob}), [], "no ancestor prim", True),
        "--mesh names a non-mesh": (lambda tmp: usd(tmp, meshes={"/root/a": blob}), ["--mesh", "/root"], "not a Mesh", True),
        "--mesh names nothing": (lambda tmp: usd(tmp, meshes={"/root/a": blob}), ["--mesh", "/nope"], "no prim at /nope", True),
        # broken animation data
        "point count changes": (
            lambda tmp: usd(tmp, meshes={"/root/mesh": with_frame(1, lambda p: p[:5])}), [], "point count changes", True),
        "NaN points": (lambda tmp: usd(tmp, meshes={"/root/mesh": with_frame(2, nan_at)}), [], "NaN or infinite", True),
        "infinite points": (lambda tmp: usd(tmp, meshes={"/root/mesh": with_frame(0, inf_at)}), [], "NaN or infinite", True),
        "points of the wrong type": (flat_points, [], "not an array of 3D points", True),
        "face index out of range": (
            lambda tmp: usd(tmp, meshes={"/root/mesh": blob}, indices=INDICES[:-1] + [6]), [], "out of range", True),
        "negative face index": (
            lambda tmp: usd(tmp, meshes={"/root/mesh": blob}, indices=[-1] + INDICES[1:]), [], "out of range", True),
        "face counts do not add up": (
            lambda tmp: usd(tmp, meshes={"/root/mesh": blob}, counts=[4, 3, 4]), [], "do not add up", True),
        "face with two corners": (
            lambda tmp: usd(tmp, meshes={"/root/mesh": blob}, counts=[4, 3, 2, 1]), [], "fewer than 3 vertices", True),
        "topology changes over time": (changing_topology, [], "topology (faceVertexIndices) changes", True),
        "all points coincide": (
            lambda tmp: usd(tmp, meshes={"/root/mesh": {t: np.ones((6, 3)) for t in blob}}), [], "zero extent", True),
        "timeCodesPerSecond 0": (lambda tmp: usd(tmp, meshes={"/root/mesh": blob}, rate=0.0), [], "timeCodesPerSecond", True),
        # counts and options the data cannot support
        "fewer vertices than bones": (lambda tmp: usd(tmp, meshes={"/root/mesh": blob}), ["--bones", "7"], "only 6 vertices", True),
        "negative bones": (lambda tmp: usd(tmp, meshes={"/root/mesh": blob}), ["--bones", "-1"], "--bones must be at least 1", False),
        "negative max influences": (
            lambda tmp: usd(tmp, meshes={"/root/mesh": blob}), ["--max-influences", "-2"], "--max-influences must be", False),
        "negative tolerance": (lambda tmp: usd(tmp, meshes={"/root/mesh": blob}), ["--tolerance", "-1"], "--tolerance", False),
        "NaN tolerance": (lambda tmp: usd(tmp, meshes={"/root/mesh": blob}), ["--tolerance", "nan"], "--tolerance", False),
        "fps 0": (lambda tmp: usd(tmp, meshes={"/root/mesh": blob}), ["--fps", "0"], "--fps must be", False),
        "rest frame out of range": (
            lambda tmp: usd(tmp, meshes={"/root/mesh": blob}), ["--rest-frame", "9"], "rest frame 9 is out of range", True),
        # OBJ sequences
        "OBJ frames with different faces": (
            seq([(TETRA, TETRA_FACES), (moved, TETRA_FACES[::-1])]), [], "faces differ", True),
        "OBJ frames with different vertex counts": (
            seq([(TETRA, TETRA_FACES), (np.vstack([moved, moved[:1]]), TETRA_FACES)]), [], "5 vertices but frame0.obj has 4", True),
        "OBJ with 2D vertices": (text("frame0.obj", "v 0 0\nv 1 0\nv 0 1\nf 1 2 3\n"), [], "3 coordinates", True),
        "OBJ sequence of one frame": (seq([(TETRA, TETRA_FACES)]), [], "at least 2 frames", True),
        "--mesh with an OBJ sequence": (
            seq([(TETRA, TETRA_FACES), (moved, TETRA_FACES)]), ["--mesh", "/a"], "applies to USD stages only", True),
    }


INPUT_CASES = list(_input_cases())


@pytest.mark.parametrize("case", INPUT_CASES)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capfd, case):
    build, options, message, names_input = _input_cases()[case]
    source = build(tmp_path)
    before = listing(tmp_path)
    snapshot = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    rc, out, err = run_cli(["decompose", source, "-o", tmp_path / "out.usda", *options], capfd)
    line = one_error_line(err)
    assert rc == 2, line
    assert message in line
    if names_input:
        assert line.endswith(")") and source.name in line, line  # (<file or prim>)
    assert out == ""
    assert listing(tmp_path) == before  # no OUT, no temporary file
    assert {p: p.read_bytes() for p in snapshot} == snapshot  # the input untouched


def test_obj_vertices_are_never_silently_regrouped(tmp_path):
    # 6 two-coordinate vertices are 12 numbers: reshaping them to [-1, 3] would make 4 wrong points.
    folder = tmp_path / "seq"
    folder.mkdir()
    for i in range(2):
        (folder / f"f{i}.obj").write_text("".join(f"v {j} {i}\n" for j in range(6)) + "f 1 2 3\n")
    with pytest.raises(InputError, match="3 coordinates"):
        load_animation(folder)


# ------------------------------------------------------- run failures: exit 1


def test_too_many_distinct_bones_is_a_run_failure(tmp_path, capfd):
    # Six vertices but two of them move identically: six distinct bones cannot be made.
    samples = moving_points()
    for points in samples.values():
        points[5] = points[0]
    source = author_stage(tmp_path / "in.usda", {"/root/mesh": samples}, indices=[0, 1, 2, 3, 3, 2, 4, 4, 2, 0])
    rc, out, err = run_cli(["decompose", source, "-o", tmp_path / "out.usda", "--bones", "6", "--quiet"], capfd)
    assert rc == 1
    assert "distinct bones" in one_error_line(err)
    assert listing(tmp_path) == {"in.usda"}


def test_a_failed_final_write_is_exit_1_and_keeps_the_old_output(tmp_path, capfd, monkeypatch):
    out = tmp_path / "rig.usda"
    out.write_text("previous run")
    monkeypatch.setattr(Sdf.Layer, "Export", lambda self, *args, **kwargs: False)  # e.g. the disk is full
    rc, _, err = run_cli(["decompose", TUBE, "-o", out, *FAST], capfd)
    assert rc == 1
    assert "cannot write the USD file" in one_error_line(err)
    assert out.read_text() == "previous run"
    assert listing(tmp_path) == {"rig.usda"}


def test_internal_errors_are_one_line_exit_1_and_debug_shows_the_traceback(tmp_path, capfd, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("first line\nsecond line")

    monkeypatch.setattr(ssdr, "decompose", broken)
    argv = ["decompose", TUBE, "-o", tmp_path / "out.usda", *FAST]
    rc, _, err = run_cli(argv, capfd)
    assert rc == 1
    line = one_error_line(err)
    assert "internal error: RuntimeError: first line second line (rerun with --debug)" in line
    rc, _, err = run_cli([*argv, "--debug"], capfd)
    assert rc == 1
    assert "Traceback" in err and "RuntimeError: first line" in err
    assert err.rstrip().splitlines()[-1].startswith("warpskin: error: internal error")
    assert listing(tmp_path) == set()


def test_debug_shows_the_traceback_of_an_input_error_too(tmp_path, capfd):
    rc, _, err = run_cli(["decompose", tmp_path / "missing.usdc", "-o", tmp_path / "o.usda", "--debug"], capfd)
    assert rc == 2
    assert "Traceback" in err and "InputError" in err
    assert err.rstrip().splitlines()[-1].startswith("warpskin: error: file not found")


def test_messages_with_newlines_stay_on_one_line(tmp_path, capfd, monkeypatch):
    def broken(*args, **kwargs):
        raise InputError("bad\nthing", "some/file")

    monkeypatch.setattr(warpskin.io, "load_animation", broken)
    rc, _, err = run_cli(["decompose", TUBE, "-o", tmp_path / "o.usda"], capfd)
    assert rc == 2
    assert one_error_line(err) == "warpskin: error: bad thing (some/file)"


def test_native_warnings_while_loading_do_not_add_lines(tmp_path, capfd, monkeypatch):
    # OpenUSD prints its own warnings about damaged files on fd 2; the CLI keeps them out.
    real = warpskin.io.load_animation

    def noisy(*args, **kwargs):
        os.write(2, b"Warning: in SdfPath at line 64 -- Invalid prim name\n")
        print("RuntimeWarning: invalid value", file=sys.stderr)
        return real(*args, **kwargs)

    monkeypatch.setattr(warpskin.io, "load_animation", noisy)
    rc, _, err = run_cli(["decompose", TUBE, "-o", tmp_path / "o.usda", "--bones", "301"], capfd)
    assert rc == 2
    assert "301 bones" in one_error_line(err)
    rc, _, err = run_cli(["decompose", TUBE, "-o", tmp_path / "o.usda", "--bones", "301", "--debug"], capfd)
    assert "Invalid prim name" in err  # --debug shows everything


def test_api_errors_are_documented_types_with_exit_codes(tmp_path):
    assert issubclass(InputError, WarpskinError) and InputError.exit_code == 2
    assert issubclass(OutputError, WarpskinError) and OutputError.exit_code == 2
    assert issubclass(SolveError, WarpskinError) and SolveError.exit_code == 1
    assert (warpskin.WarpskinError, warpskin.InputError) == (WarpskinError, InputError)
    anim, _, _ = synthetic.tube(frames=3)
    with pytest.raises(InputError):
        load_animation(tmp_path / "missing.usda")
    with pytest.raises(InputError):
        warpskin.decompose(anim, bones=0)
    with pytest.raises(InputError):
        warpskin.decompose(dataclasses.replace(anim, time_codes_per_second=float("nan")), bones=2)
    result = warpskin.decompose(anim, bones=2, max_influences=1, iterations=1)
    with pytest.raises(OutputError) as refused:
        write_usd(result, tmp_path / "missing" / "rig.usda")
    assert refused.value.exit_code == 2
    result.skinning.weights[3, 0] = np.nan
    with pytest.raises(SolveError, match="NaN"):
        write_usd(result, tmp_path / "rig.usda")
    assert listing(tmp_path) == set()



@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_point_names_its_frame(bad):
    # validate() finds non-finite frames by per-frame max and min, not a [T, N, 3] mask:
    # each kind of non-finite value must still be caught, and at the right frame.
    anim, _, _ = synthetic.tube(frames=6)
    frames = anim.frames.copy()
    frames[4, 7, 2] = bad
    with pytest.raises(InputError, match="frame 4 "):
        dataclasses.replace(anim, frames=frames).validate()
    assert anim.validate() is anim


@pytest.mark.parametrize("solve", ["decompose", "extract_skeleton", "fit_transforms", "fit_rig"])
def test_the_solvers_name_a_non_finite_frame_and_leave_the_input_alone(device, solve):
    # The solvers skip validate()'s pass over the frames: the upload's normalising pass on
    # the device checks them instead. The same error must come out of every entry point.
    anim, truth, _ = synthetic.tube(frames=6)
    frames = anim.frames.copy()
    frames[3, 5, 1] = np.nan
    bad = dataclasses.replace(anim, frames=frames)
    kept = frames.copy()
    calls = {
        "decompose": lambda: warpskin.decompose(bad, bones=2, iterations=1, device=device),
        "extract_skeleton": lambda: warpskin.extract_skeleton(bad, 3, iterations=1, device=device),
        "fit_transforms": lambda: warpskin.fit_transforms(bad, truth.indices, truth.weights, device=device),
        "fit_rig": lambda: warpskin.fit_rig(bad, truth.transforms, iterations=1, device=device),
    }
    with pytest.raises(InputError, match="frame 3 "):
        calls[solve]()
    np.testing.assert_array_equal(bad.frames, kept)


# ---------------------------------------------------------------------- output


def test_output_goes_through_a_hidden_temporary_file_and_a_rename(tmp_path, capfd, monkeypatch):
    out = tmp_path / "rig.usdc"
    out.write_bytes(b"previous run")
    seen = []
    real_replace = os.replace

    def watching_replace(src, dst):
        # At the rename: the new file is complete beside OUT, OUT still holds the old run.
        seen.append((Path(src), Path(dst), out.read_bytes(), validation_errors(src)))
        real_replace(src, dst)

    monkeypatch.setattr(atomic_io.os, "replace", watching_replace)
    rc, _, err = run_cli(["decompose", TUBE, "-o", out, *FAST], capfd)
    assert rc == 0, err
    (src, dst, old, errors), *_ = seen
    assert dst == out and src.parent == out.parent and src.name.startswith(".rig.tmp-") and src.suffix == ".usdc"
    assert old == b"previous run" and errors == []
    assert listing(tmp_path) == {"rig.usdc"}
    assert validation_errors(out) == []


def _never(*args, **kwargs):
    raise AssertionError("work started before the output path was checked")


def _output_cases(tmp_path: Path) -> dict:
    source = tmp_path / "in.usdc"
    shutil.copy(TUBE, source)
    (tmp_path / "link.usdc").symlink_to(source)
    os.link(source, tmp_path / "hard.usdc")
    (tmp_path / "folder.usda").mkdir()
    return {
        "missing folder": (source, tmp_path / "no" / "out.usda", "does not exist"),
        "unwritable folder": (source, tmp_path / "out.usda", "not writable"),
        "OUT is IN": (source, source, "overwrite the input"),
        "OUT is IN, spelled differently": (source, tmp_path / "." / "x" / ".." / "in.usdc", "overwrite the input"),
        "OUT is a symlink to IN": (source, tmp_path / "link.usdc", "overwrite the input"),
        "OUT is a hard link to IN": (source, tmp_path / "hard.usdc", "overwrite the input"),
        "OUT is a folder": (source, tmp_path / "folder.usda", "is a folder"),
        "report in a missing folder": (source, tmp_path / "out.usda", "does not exist"),
    }


@pytest.mark.parametrize(
    "case",
    ["missing folder", "unwritable folder", "OUT is IN", "OUT is IN, spelled differently", "OUT is a symlink to IN",
     "OUT is a hard link to IN", "OUT is a folder", "report in a missing folder"],
)
def test_output_problems_are_reported_before_any_work(tmp_path, capfd, monkeypatch, case):
    (tmp_path / "x").mkdir()
    source, out, message = _output_cases(tmp_path)[case]
    extra = []
    if case == "unwritable folder":
        real_access = os.access
        monkeypatch.setattr(atomic_io.os, "access", lambda p, mode: False if Path(p) == tmp_path else real_access(p, mode))
    if case == "report in a missing folder":
        extra = ["--report", tmp_path / "nowhere" / "r.json"]
    monkeypatch.setattr(warpskin.io, "load_animation", _never)
    monkeypatch.setattr(ssdr, "decompose", _never)
    monkeypatch.setattr(warpskin.device, "init_warp", _never)
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    rc, out_text, err = run_cli(["decompose", source, "-o", out, *FAST, *extra], capfd)
    assert rc == 2
    assert message in one_error_line(err)
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before


def test_a_failed_run_keeps_an_existing_output(tmp_path, capfd):
    out = tmp_path / "rig.usda"
    out.write_text("previous run")
    samples = moving_points()
    samples[2.0][1, 1] = np.nan
    source = author_stage(tmp_path / "in.usda", {"/root/mesh": samples})
    rc, _, err = run_cli(["decompose", source, "-o", out, "--bones", "2", "--quiet"], capfd)
    assert rc == 2 and "NaN" in one_error_line(err)
    assert out.read_text() == "previous run"
    assert listing(tmp_path) == {"rig.usda", "in.usda"}


# ------------------------------------------------------------------------- run


def _module_env() -> dict:
    env = dict(os.environ)
    env.pop("WARPSKIN_DEBUG", None)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _default_sigint() -> None:
    """In the child: Ctrl-C back to the default, whatever the test runner inherited.

    A shell's background job starts with SIGINT ignored, Python keeps an
    ignored SIGINT ignored, and the child would then never see the Ctrl-C.
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _read_until(fd: int, proc: subprocess.Popen, marker: bytes, timeout: float = 120.0) -> bytes:
    """Read a pty (or pipe) fd until ``marker`` shows up or the process ends."""
    seen = b""
    deadline = time.monotonic() + timeout
    while marker not in seen and time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.5)
        if ready:
            try:
                chunk = os.read(fd, 65536)
            except OSError:  # EIO: the child closed its end
                break
            if not chunk:
                break
            seen += chunk
        elif proc.poll() is not None:
            break
    return seen


def _drain(fd: int, proc: subprocess.Popen, timeout: float = 120.0) -> bytes:
    """Everything left on ``fd`` until the process exits (keeps a pty from filling up)."""
    seen = b""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.2)
        if ready:
            try:
                chunk = os.read(fd, 65536)
            except OSError:
                chunk = b""
            if chunk:
                seen += chunk
                continue
        if proc.poll() is not None and not ready:
            break
        if proc.poll() is not None and ready:
            break
    return seen


def test_ctrl_c_during_the_solve_leaves_no_file(tmp_path):
    # The real entry point, with stderr on a terminal so the progress bar runs; Ctrl-C once it shows E_RMS.
    out = tmp_path / "rig.usda"
    report = tmp_path / "report.json"
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # a 0-column terminal shows no bar
    argv = [sys.executable, "-m", "warpskin", "decompose", str(CREATURE), "-o", str(out), "--report", str(report),
            "--bones", "24", "--iterations", "5000", "--tolerance", "0"]
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=slave, cwd=ROOT,
                            env=_module_env(), preexec_fn=_default_sigint)
    os.close(slave)
    try:
        shown = _read_until(master, proc, b"E_RMS")
        assert b"E_RMS" in shown, f"no progress seen: {shown!r}"
        assert proc.poll() is None, "the run ended before it could be interrupted"
        proc.send_signal(signal.SIGINT)
        shown += _drain(master, proc)
        rc = proc.wait(timeout=120)
        stdout = proc.stdout.read()
    finally:
        os.close(master)
        if proc.poll() is None:
            proc.kill()
    text = shown.decode(errors="replace").replace("\r\n", "\n")  # a terminal ends lines with CR LF
    assert rc == 130, text
    assert "Traceback" not in text
    lines = [line.rsplit("\r", 1)[-1].strip() for line in text.split("\n")]
    assert [line for line in lines if line][-1] == "warpskin: interrupted; no output written"
    assert stdout == b""
    assert listing(tmp_path) == set()  # no OUT, no report, no temporary file


SLOW_RENAME = textwrap.dedent(
    """
    import os, sys, time
    real_replace = os.replace
    def slow_replace(src, dst):
        print("WRITTEN", src, flush=True)  # the temporary file is complete; the rename has not happened
        time.sleep(120)
        real_replace(src, dst)
    os.replace = slow_replace
    from warpskin.cli import main
    sys.exit(main(sys.argv[1:]))
    """
)


@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_during_the_write_keeps_the_old_output(tmp_path, signum, status):
    out = tmp_path / "rig.usdc"
    out.write_bytes(b"previous run")
    argv = [sys.executable, "-c", SLOW_RENAME, "decompose", str(TUBE), "-o", str(out), *FAST]
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT,
                            env=_module_env(), preexec_fn=_default_sigint)
    try:
        line = _read_until(proc.stdout.fileno(), proc, b"\n")
        assert line.startswith(b"WRITTEN"), (line, proc.stderr.read() if proc.poll() is not None else b"")
        temporary = Path(line.split(None, 1)[1].strip().decode())
        assert temporary.exists() and temporary.parent == tmp_path
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == status
    assert err.decode().strip() == "warpskin: interrupted; no output written"
    assert out.read_bytes() == b"previous run"
    assert listing(tmp_path) == {"rig.usdc"}  # the temporary file is gone


def test_keyboard_interrupt_in_process_leaves_no_file(tmp_path, capfd, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(ssdr, "decompose", interrupted)
    rc, out, err = run_cli(["decompose", TUBE, "-o", tmp_path / "rig.usda", *FAST], capfd)
    assert rc == 130
    assert err.strip() == "warpskin: interrupted; no output written" and out == ""
    assert listing(tmp_path) == set()
    assert signal.getsignal(signal.SIGTERM) is not cli._raise_terminated  # the handler is put back


@pytest.mark.skipif(not wp.is_cuda_available(), reason="needs a CUDA GPU")
def test_a_cuda_device_that_does_not_exist(tmp_path, capfd):
    rc, _, err = run_cli(["decompose", TUBE, "-o", tmp_path / "o.usda", "--device", "cuda:99"], capfd)
    assert rc == 2
    assert "no such CUDA device: cuda:99" in one_error_line(err)
    assert listing(tmp_path) == set()


# ---------------------------------------------------------------------- memory


def test_memory_estimate_counts_the_big_arrays():
    small = estimate_decompose_memory(1000, 10, 8, 4)
    n, t, b, k = 200_000, 500, 60, 4
    big = estimate_decompose_memory(n, t, b, k, face_corner_count=6 * n, device="cuda:0")
    # At least: the device frames, the frame moments and transforms, the sparse weights.
    assert big.device_bytes >= 12 * t * n + 2 * 128 * t * b + 24 * n * k
    # At most a small multiple of them: an estimate, not a blanket refusal.
    assert big.device_bytes <= 3 * (12 * t * n + 2 * 128 * t * b + 24 * n * k) + 48 * 8 * n
    assert big.device_peak == big.device_bytes + resources.CUDA_OVERHEAD_BYTES
    assert big.host_peak < big.device_bytes  # with CUDA the host holds no frame copy
    cpu = dataclasses.replace(big, device="cpu")
    assert cpu.device_peak == 0 and cpu.host_peak >= cpu.device_bytes + cpu.host_bytes  # CPU arrays are host memory
    for grown in (estimate_decompose_memory(2000, 10, 8, 4), estimate_decompose_memory(1000, 20, 8, 4),
                  estimate_decompose_memory(1000, 10, 16, 4), estimate_decompose_memory(1000, 10, 8, 8)):
        assert grown.device_bytes > small.device_bytes
    assert estimate_decompose_memory(1000, 10, 2, 8) == estimate_decompose_memory(1000, 10, 2, 2)  # K <= B


def test_memory_check_decision_and_message():
    estimate = MemoryEstimate("cuda:0", device_bytes=12 << 30, host_bytes=1 << 30, write_bytes=1 << 29)
    check_memory(estimate, host_available=64 << 30, device_available=80 << 30)  # fits
    with pytest.raises(SolveError) as error:
        check_memory(estimate, "horse.usdc", host_available=64 << 30, device_available=3 << 30)
    assert str(error.value) == (
        "the decomposition needs about 12.5 GiB on cuda:0, 3.0 GiB free "
        "(use fewer frames or vertices, or another GPU) (horse.usdc)"
    )
    assert error.value.exit_code == 1
    with pytest.raises(SolveError, match=r"needs about 1\.1 GiB on the host, 0\.5 GiB available"):
        check_memory(estimate, host_available=512 << 20, device_available=80 << 30)
    cpu = dataclasses.replace(estimate, device="cpu")
    with pytest.raises(SolveError, match=r"needs about 13\.1 GiB on the host \(cpu device\), 8\.0 GiB available"):
        check_memory(cpu, host_available=8 << 30)
    check_memory(cpu, host_available=14 << 30)


def test_memory_check_can_be_skipped(monkeypatch):
    estimate = MemoryEstimate("cpu", device_bytes=1 << 40, host_bytes=0, write_bytes=0)
    with pytest.raises(SolveError):
        check_memory(estimate, host_available=1 << 30)
    monkeypatch.setenv(resources.SKIP_ENV, "1")
    check_memory(estimate, host_available=1 << 30)


def test_available_memory_reads_meminfo_and_cgroup_limits(tmp_path, monkeypatch):
    meminfo = tmp_path / "meminfo"
    meminfo.write_text("MemTotal:       32000000 kB\nMemFree:  1000 kB\nMemAvailable:   16000000 kB\n")
    assert resources._read_meminfo(str(meminfo))["MemAvailable"] == 16000000 * 1024
    cgroup = tmp_path / "cgroup"
    cgroup.mkdir()
    (cgroup / "memory.max").write_text("8589934592\n")
    (cgroup / "memory.current").write_text("4294967296\n")
    (cgroup / "memory.stat").write_text("anon 1\ninactive_file 1073741824\n")
    assert resources._cgroup_memory_left(str(cgroup)) == 5 << 30
    (cgroup / "memory.max").write_text("max\n")
    assert resources._cgroup_memory_left(str(cgroup)) is None
    assert resources._cgroup_memory_left(str(tmp_path / "none")) is None
    real = resources.available_host_memory()
    assert real is None or real > 0
    assert resources.available_device_memory("cpu") is None
    if wp.is_cuda_available():
        assert resources.available_device_memory("cuda:0") > 0


def test_decompose_refuses_before_allocating(tmp_path, capfd, monkeypatch):
    monkeypatch.setattr(resources, "available_host_memory", lambda: 1 << 20)  # 1 MiB free
    monkeypatch.setattr(ssdr_solver, "upload", _never)  # the first device allocation
    anim, _, _ = synthetic.tube(frames=4)
    with pytest.raises(SolveError, match=r"needs about .* on the host \(cpu device\), 1 MiB available"):
        ssdr.decompose(anim, bones=4)
    # Through the CLI: exit 1, one line, nothing written (the loader's own check comes first).
    rc, _, err = run_cli(["decompose", TUBE, "-o", tmp_path / "o.usda", *FAST], capfd)
    assert rc == 1
    assert "needs about" in one_error_line(err) and "1 MiB available" in err
    assert listing(tmp_path) == set()


@pytest.mark.skipif(not wp.is_cuda_available(), reason="needs a CUDA GPU")
def test_decompose_refuses_when_the_gpu_is_too_small(monkeypatch):
    monkeypatch.setattr(resources, "available_device_memory", lambda device: 1 << 20)
    monkeypatch.setattr(ssdr_solver, "upload", _never)
    anim, _, _ = synthetic.tube(frames=4)
    with pytest.raises(SolveError, match=r"needs about .* on cuda:0, 1 MiB free"):
        ssdr.decompose(anim, bones=4, device="cuda:0")
    monkeypatch.undo()
    free = resources.available_device_memory("cuda:0")
    assert 0 < free <= wp.get_device("cuda:0").total_memory


CUDA_PEAK = textwrap.dedent(
    """
    import json, sys
    import warp as wp
    from warpskin import synthetic
    from warpskin.device import init_warp
    from warpskin.ssdr.memory import estimate_decompose_memory
    from warpskin.ssdr import decompose

    n, t, b, k = (int(v) for v in sys.argv[1:5])
    init_warp("cuda:0")
    anim, _, _ = synthetic.articulated(n, t, 8, seed=0, max_influences=2)
    before = wp.get_mempool_used_mem_high("cuda:0")
    decompose(anim, bones=b, max_influences=k, iterations=3, device="cuda:0")
    peak = wp.get_mempool_used_mem_high("cuda:0") - before
    estimate = estimate_decompose_memory(n, t, b, k, face_corner_count=anim.face_indices.size, device="cuda:0")
    print(json.dumps({"peak": peak, "estimate": estimate.device_bytes}))
    """
)


@pytest.mark.skipif(not wp.is_cuda_available(), reason="needs a CUDA GPU")
@pytest.mark.parametrize("n, t, b, k", [(40_000, 120, 24, 4), (8_000, 400, 64, 6)])
def test_cuda_memory_estimate_covers_the_real_peak(n, t, b, k):
    done = subprocess.run([sys.executable, "-c", CUDA_PEAK, str(n), str(t), str(b), str(k)], capture_output=True,
                          text=True, timeout=600, cwd=ROOT, env=_module_env())
    assert done.returncode == 0, done.stderr
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    # Never less than what the run takes; not a blanket refusal either.
    assert 0 < figures["peak"] <= figures["estimate"] <= 4 * figures["peak"] + (64 << 20), figures


def test_loaders_check_memory_before_reading_frames(tmp_path, monkeypatch):
    monkeypatch.setattr(resources, "available_host_memory", lambda: 10)  # bytes
    with pytest.raises(SolveError, match=r"reading 40 frames of 300 points needs about"):
        load_animation(TUBE)
    seq = obj_sequence(tmp_path / "seq", [(TETRA, TETRA_FACES), (TETRA + 1.0, TETRA_FACES)])
    with pytest.raises(SolveError, match=r"reading 2 frames of 4 points"):
        load_animation(seq)


GUARD_SCRIPT = textwrap.dedent(
    """
    import struct, sys
    from pxr import Usd  # imported before the cap, as the CLI does
    from warpskin.errors import InputError
    from warpskin.io import load_animation
    from warpskin.resources import address_space_limit

    path, claim = sys.argv[1], int(sys.argv[2])
    data = bytearray(open(path, "rb").read())
    # Crate header: magic, version, table of contents offset; TOC: count, then (name[16], start, size).
    toc = struct.unpack("<Q", data[16:24])[0]
    for i in range(struct.unpack("<Q", data[toc:toc + 8])[0]):
        entry = toc + 8 + 32 * i
        if data[entry:entry + 16].rstrip(b"\\0") == b"FIELDS":
            start = struct.unpack("<Q", data[entry + 16:entry + 24])[0]
    data[start:start + 8] = struct.pack("<Q", claim)  # a damaged field count
    open(path, "wb").write(bytes(data))
    try:
        with address_space_limit(1 << 30):
            load_animation(path)
    except InputError as exc:
        print("InputError", exc)
    """
)


def test_a_damaged_crate_claiming_huge_arrays_fails_under_the_cap(tmp_path):
    # 2^26 fields ask OpenUSD for ~2 GiB (harmless on a test machine if the cap failed);
    # under a 1 GiB cap the allocation fails and the loader says so.
    anim, _, _ = synthetic.tube(frames=3)
    path = write_animation(anim, tmp_path / "in.usdc")
    done = subprocess.run([sys.executable, "-c", GUARD_SCRIPT, str(path), str(1 << 26)], capture_output=True,
                          text=True, timeout=300, cwd=ROOT, env=_module_env())
    assert done.returncode == 0, done.stderr
    assert "InputError not a readable USD file" in done.stdout and "out of memory" in done.stdout, done.stdout


def test_address_space_limit_is_restored():
    import resource

    before = resource.getrlimit(resource.RLIMIT_AS)
    with resources.address_space_limit(1 << 30):
        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
        assert soft != resource.RLIM_INFINITY
        with pytest.raises(MemoryError):
            np.ones(2 << 30, dtype=np.uint8)
    assert resource.getrlimit(resource.RLIMIT_AS) == before


# ------------------------------------------------ awkward but legal meshes


def _tube():
    anim, truth, _ = synthetic.tube(frames=10)
    return anim, truth


def _resampled(truth: Skinning, rows: np.ndarray, offset: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Rest and exact LBS frames of vertices ``rows`` of the true rig, moved by ``offset`` in the rest pose."""
    rig = Skinning(truth.rest[rows] + offset, truth.indices[rows], truth.weights[rows], truth.transforms)
    return rig.rest, rig.skin()


def _own_motion(transforms: np.ndarray) -> np.ndarray:
    """The same bones carried along by a drifting, turning frame: another object's bones."""
    out = transforms.copy()
    for f in range(out.shape[0]):
        c, s = np.cos(0.05 * f), np.sin(0.05 * f)
        carry = np.array([[1.0, 0, 0, 0], [0, c, -s, 0.5 * f], [0, s, c, 0], [0, 0, 0, 1]])
        out[f] = carry @ out[f]
    return out


def _two_parts(anim: MeshAnimation, truth: Skinning, transforms: np.ndarray) -> MeshAnimation:
    """The tube and a copy 30 units away whose vertices follow ``transforms``."""
    n = anim.vertex_count
    copy = Skinning(truth.rest + [0.0, 0.0, 30.0], truth.indices, truth.weights, transforms)
    return dataclasses.replace(anim, rest=np.vstack([anim.rest, copy.rest]),
                               frames=np.concatenate([anim.frames, copy.skin()], axis=1),
                               face_counts=np.concatenate([anim.face_counts] * 2),
                               face_indices=np.concatenate([anim.face_indices, anim.face_indices + n]))


def _awkward(name: str) -> tuple[MeshAnimation, int, float]:
    """An awkward animation, its true bone count and the E_RMS its decomposition must reach."""
    anim, truth = _tube()
    n = anim.vertex_count
    if name == "quads, triangles and n-gons":
        quads = anim.face_indices.reshape(-1, 4)
        tris = np.concatenate([quads[::2, [0, 1, 2]], quads[::2, [0, 2, 3]]])
        rings = [np.arange(12), np.arange(n - 12, n)[::-1]]  # the open ends capped by 12-gons
        degenerate = [quads[1, [0, 1, 1, 2]]]  # a polygon that repeats a corner
        polys = [*quads[1::2], *tris, *rings, *degenerate]
        counts = np.array([len(p) for p in polys])
        return dataclasses.replace(anim, face_counts=counts, face_indices=np.concatenate(polys)), 4, 0.1
    if name == "isolated vertices":
        rest, frames = _resampled(truth, np.arange(0, n, 37), offset=0.5)  # in no face
        return dataclasses.replace(anim, rest=np.vstack([anim.rest, rest]),
                                   frames=np.concatenate([anim.frames, frames], axis=1)), 4, 0.1
    if name == "duplicated vertices":
        rows = np.arange(0, n, 3)
        indices = anim.face_indices.copy()
        remap = np.arange(n)
        remap[rows] = n + np.arange(rows.size)
        indices[::5] = remap[indices[::5]]  # some faces use the copies (a UV seam)
        return dataclasses.replace(anim, rest=np.vstack([anim.rest, anim.rest[rows]]),
                                   frames=np.concatenate([anim.frames, anim.frames[:, rows]], axis=1),
                                   face_indices=indices), 4, 0.1
    if name == "disconnected parts":
        return _two_parts(anim, truth, _own_motion(truth.transforms)), 8, 0.1
    if name == "static animation":
        frames = np.repeat(anim.rest[None].astype(np.float32), anim.frame_count, axis=0)
        return dataclasses.replace(anim, frames=frames), 4, 1e-3
    if name.startswith("units "):
        scale = float(name.split()[1])
        return dataclasses.replace(anim, rest=anim.rest * scale,
                                   frames=(anim.frames.astype(np.float64) * scale).astype(np.float32)), 4, 0.1
    raise KeyError(name)


AWKWARD = ["quads, triangles and n-gons", "isolated vertices", "duplicated vertices", "disconnected parts",
           "static animation", "units 1e-4", "units 1e4"]


@pytest.mark.parametrize("name", AWKWARD)
def test_awkward_meshes_decompose_to_finite_valid_rigs(tmp_path, capfd, name):
    anim, bones, e_rms = _awkward(name)
    anim.validate()
    source = write_animation(anim, tmp_path / "in.usdc")
    out, report = tmp_path / "rig.usdc", tmp_path / "report.json"
    rc, _, err = run_cli(["decompose", source, "-o", out, "--bones", bones, "--max-influences", "2", "--iterations", "30",
                          "--report", report, "--quiet"], capfd)
    assert rc == 0, err
    figures = json.loads(report.read_text())
    assert figures["vertices"] == anim.vertex_count
    assert np.isfinite(figures["e_rms"]) and figures["e_rms"] < e_rms
    assert np.isfinite(figures["frame_e_rms"]).all()
    assert validation_errors(out) == []
    back = load_skinned(out)
    skin = back.skinning
    assert all(np.isfinite(a).all() for a in (skin.rest, skin.weights, skin.transforms, back.animation.frames))
    np.testing.assert_allclose(skin.weights.sum(axis=1), 1.0, atol=1e-6)
    assert (skin.weights >= 0).all()
    # What UsdSkel plays is the animation, to the reported accuracy (E_RMS is per mille of the diagonal).
    diag = anim.bbox_diagonal()
    rms = np.sqrt(np.mean((back.animation.frames.astype(np.float64) - anim.frames) ** 2))
    assert 1000 * rms / diag < max(2 * e_rms, 1e-2)


def test_disconnected_parts_sharing_bones_are_recovered():
    # Two copies of the tube 30 units apart, both moved by the same 4 bones (exact LBS).
    # Far-pair splits in trajectory space cut the copies apart first (E_RMS ~3.23 for every
    # seed); the patch-split candidate a mesh of several parts adds fits bones across both.
    anim, truth = _tube()
    result = ssdr.decompose(_two_parts(anim, truth, truth.transforms), bones=4, max_influences=2, iterations=30)
    assert result.report.e_rms < 0.1


# -------------------------------------------------------------------- numerics


def _rigid_two_bone(points: np.ndarray, frames: int = 6) -> MeshAnimation:
    """Half the points turn about z, the other half translate: an exact 2-bone rig."""
    angles = np.linspace(0.0, 1.0, frames)
    out = np.empty((frames, *points.shape))
    half = points.shape[0] // 2
    for f, a in enumerate(angles):
        c, s = np.cos(a), np.sin(a)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        out[f, :half] = points[:half] @ rot.T
        out[f, half:] = points[half:] + [0.0, 0.3 * a, 0.2 * a]
    return MeshAnimation(points, out, np.zeros(0), np.zeros(0), np.arange(float(frames)))


@pytest.mark.parametrize("shape", ["flat sheet", "collinear", "one vertex per bone", "two points per bone"])
def test_degenerate_bone_geometry_gives_proper_rotations(shape):
    # Kabsch on coplanar, collinear or single points: H is rank 2, 1 or 0, yet R must be a rotation.
    rng = np.random.default_rng(3)
    if shape == "flat sheet":
        points = np.c_[rng.normal(size=(40, 2)), np.zeros(40)]
    elif shape == "collinear":
        points = np.c_[np.linspace(-1, 1, 30), np.zeros(30), np.zeros(30)] + [0.0, 0.5, 0.0]
    elif shape == "one vertex per bone":
        points = rng.normal(size=(4, 3))
    else:
        points = rng.normal(size=(4, 3))
    anim = _rigid_two_bone(points)
    bones = 4 if shape == "one vertex per bone" else 2
    result = ssdr.decompose(anim, bones=bones, max_influences=2, iterations=5)
    skin = result.skinning
    assert all(np.isfinite(a).all() for a in (skin.weights, skin.transforms))
    r = skin.transforms[..., :3, :3]
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape), atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-6)
    np.testing.assert_allclose(skin.weights.sum(axis=1), 1.0, atol=1e-9)
    assert np.isfinite(result.report.e_rms) and np.isfinite(result.report.max_error)


def test_no_nan_ever_reaches_a_file(tmp_path):
    anim, _, _ = synthetic.tube(frames=4)
    result = ssdr.decompose(anim, bones=2, max_influences=2, iterations=2)
    for array in ("weights", "transforms", "rest"):
        broken = dataclasses.replace(result, skinning=dataclasses.replace(result.skinning))
        values = getattr(broken.skinning, array).copy()
        values.reshape(-1)[5] = np.inf if array == "rest" else np.nan
        setattr(broken.skinning, array, values)
        with pytest.raises(SolveError, match="NaN or infinite"):
            write_usd(broken, tmp_path / "rig.usda")
    assert listing(tmp_path) == set()


@pytest.mark.parametrize("suffix", [".usda", ".usdc"])
def test_same_seed_gives_the_same_file(tmp_path, capfd, suffix, device):
    files = []
    for run in range(2):
        out = tmp_path / f"run{run}{suffix}"
        rc, _, err = run_cli(["decompose", TUBE, "-o", out, "--bones", "5", "--max-influences", "3",
                              "--iterations", "4", "--seed", "7", "--quiet", "--device", str(device)], capfd)
        assert rc == 0, err
        files.append(out.read_bytes())
    assert files[0] == files[1]
    other = tmp_path / f"seed8{suffix}"
    assert run_cli(["decompose", TUBE, "-o", other, *FAST, "--seed", "8"], capfd)[0] == 0
    assert validation_errors(other) == []
