"""Mesh sequences (OBJ / PLY / OFF, one file per frame) through trimesh."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from warpskin.errors import InputError
from warpskin.io import load_animation, write_animation
from warpskin.io.meshseq import load_mesh_sequence, natural_key, sequence_files
from warpskin.io.usd_read import load_usd

TRIANGLES = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]])  # a tetrahedron


def rest_points() -> np.ndarray:
    return np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def frame_points(frame: int) -> np.ndarray:
    """Frame ``frame`` is the tetrahedron moved ``frame`` units along x: order is visible."""
    return rest_points() + [float(frame), 0.0, 0.5 * frame]


def write_frame(path: Path, points: np.ndarray, faces: np.ndarray = TRIANGLES) -> Path:
    import trimesh

    trimesh.Trimesh(points, faces, process=False).export(path)
    return path


def write_sequence(folder: Path, numbers, pattern: str = "frame{}.obj") -> list[Path]:
    folder.mkdir(exist_ok=True)
    return [write_frame(folder / pattern.format(n), frame_points(n)) for n in numbers]


def test_natural_order():
    names = ["frame10.obj", "frame2.obj", "Frame1.obj", "frame2b.obj", "frame02.ply"]
    expected = ["Frame1.obj", "frame2.obj", "frame02.ply", "frame2b.obj", "frame10.obj"]
    assert sorted(names, key=natural_key) == expected


def test_folder_in_natural_order(tmp_path):
    write_sequence(tmp_path / "seq", [10, 2, 1, 3])
    (tmp_path / "seq" / "notes.txt").write_text("ignored")
    anim = load_animation(tmp_path / "seq", fps=30.0)
    assert anim.frame_count == 4
    np.testing.assert_allclose(anim.frames[:, 0, 0], [1, 2, 3, 10], atol=1e-6)
    np.testing.assert_array_equal(anim.time_codes, [0, 1, 2, 3])
    np.testing.assert_allclose(anim.rest, frame_points(1), atol=1e-6)
    np.testing.assert_array_equal(anim.face_counts, [3, 3, 3, 3])
    np.testing.assert_array_equal(anim.face_indices, TRIANGLES.reshape(-1))
    assert (anim.time_codes_per_second, anim.up_axis, anim.name, anim.mesh_path) == (30.0, "Y", "seq", "")
    assert anim.source == str(tmp_path / "seq")


def test_glob_of_ply_files(tmp_path):
    for n in (1, 2, 11):
        write_frame(tmp_path / f"horse_{n}.ply", frame_points(n))
    write_frame(tmp_path / "other_5.ply", frame_points(5))
    anim = load_mesh_sequence(str(tmp_path / "horse_*.ply"), rest_frame=2)
    np.testing.assert_allclose(anim.frames[:, 0, 0], [1, 2, 11], atol=1e-6)
    np.testing.assert_allclose(anim.rest, frame_points(11), atol=1e-6)
    assert anim.name == "horse"
    # The same through load_animation's dispatch.
    assert load_animation(str(tmp_path / "horse_*.ply")).frame_count == 3


def test_mixed_formats_in_a_folder(tmp_path):
    write_frame(tmp_path / "f1.obj", frame_points(1))
    write_frame(tmp_path / "f2.ply", frame_points(2))
    write_frame(tmp_path / "f3.off", frame_points(3))
    anim = load_animation(tmp_path)
    np.testing.assert_allclose(anim.frames[:, 0, 0], [1, 2, 3], atol=1e-6)


def test_polygons_are_triangulated(tmp_path):
    quad = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n"
    (tmp_path / "q0.obj").write_text(quad)
    (tmp_path / "q1.obj").write_text(quad.replace("v 1 1 0", "v 1 1 1"))
    anim = load_animation(tmp_path)
    assert anim.face_count == 2 and (anim.face_counts == 3).all()


def test_vertex_count_mismatch_names_the_file(tmp_path):
    write_sequence(tmp_path, [1, 2, 3])
    grown = np.vstack([frame_points(4), [[2.0, 2.0, 2.0]]])
    write_frame(tmp_path / "frame4.obj", grown, np.vstack([TRIANGLES, [[1, 2, 4]]]))
    write_frame(tmp_path / "frame5.obj", grown)
    with pytest.raises(InputError, match="5 vertices but frame1.obj has 4") as info:
        load_animation(tmp_path)
    assert info.value.where == str(tmp_path / "frame4.obj")


def test_face_mismatch_names_the_file(tmp_path):
    write_sequence(tmp_path, [1, 2])
    write_frame(tmp_path / "frame3.obj", frame_points(3), TRIANGLES[:, ::-1])
    with pytest.raises(InputError, match="faces differ") as info:
        load_animation(tmp_path)
    assert info.value.where == str(tmp_path / "frame3.obj")


def test_bad_sequences(tmp_path):
    with pytest.raises(InputError, match="no OBJ/PLY/OFF files"):
        load_animation(tmp_path)
    with pytest.raises(InputError, match="no OBJ/PLY/OFF files match"):
        load_animation(str(tmp_path / "*.obj"))
    with pytest.raises(InputError, match="file not found"):
        load_animation(tmp_path / "missing.obj")
    single = write_frame(tmp_path / "only.obj", frame_points(0))
    with pytest.raises(InputError, match="at least 2 frames"):
        load_animation(single)
    (tmp_path / "broken.ply").write_bytes(b"not a ply at all")
    with pytest.raises(InputError, match="cannot read the mesh") as info:
        load_animation(tmp_path)
    assert info.value.where == str(tmp_path / "broken.ply")
    with pytest.raises(InputError, match="applies to USD"):
        load_animation(tmp_path, mesh="/m")


def test_rest_frame_out_of_range(tmp_path):
    write_sequence(tmp_path, [0, 1])
    with pytest.raises(InputError, match="rest frame 5 is out of range"):
        load_mesh_sequence(tmp_path, rest_frame=5)


def test_sequence_files_keeps_literal_names(tmp_path):
    # A file name with glob characters is still found as itself.
    path = write_frame(tmp_path / "take[1].obj", frame_points(0))
    assert sequence_files(path) == [path]


def test_sequence_to_usd_round_trip(tmp_path):
    write_sequence(tmp_path / "seq", range(5))
    anim = load_animation(tmp_path / "seq")
    back = load_usd(write_animation(anim, tmp_path / "seq.usdc"))
    np.testing.assert_array_equal(back.frames, anim.frames)
    np.testing.assert_array_equal(back.face_indices, anim.face_indices)
    assert back.name == "seq"
