"""``warpskin info`` and :mod:`warpskin.info`: samples, UsdSkel assets, mesh sequences, errors."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from warpskin import cli, synthetic
from warpskin.info import format_info, stage_info
from warpskin.io import write_usd
from warpskin.model import Decomposition

ROOT = Path(__file__).resolve().parents[1]
TUBE = ROOT / "usd_samples" / "tube.usdc"
CREATURE = ROOT / "usd_samples" / "creature.usdc"


def one_error_line(err: str) -> str:
    lines = err.splitlines()
    assert len(lines) == 1, f"expected one stderr line, got: {err!r}"
    assert lines[0].startswith("warpskin: error:") and "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize(
    "path, vertices, faces, face_sizes",
    [(TUBE, 300, 288, {"4": 288}), (CREATURE, 1808, 3584, {"3": 3584})],
)
def test_samples(path, vertices, faces, face_sizes):
    info = stage_info(path)
    assert (info["up_axis"], info["meters_per_unit"], info["time_codes_per_second"]) == ("Y", 0.01, 24.0)
    assert (info["start_time_code"], info["end_time_code"]) == (0.0, 39.0)
    assert info["default_prim"] == f"/{path.stem}" and info["format"] == "usdc"
    (mesh,) = info["meshes"]
    assert (mesh["path"], mesh["vertices"], mesh["faces"], mesh["face_sizes"]) == (
        f"/{path.stem}/mesh", vertices, faces, face_sizes
    )
    assert mesh["triangles"] == sum((int(k) - 2) * n for k, n in face_sizes.items())
    assert (mesh["time_samples"], mesh["first_time_code"], mesh["last_time_code"]) == (40, 0.0, 39.0)
    assert mesh["skeleton"] is None and info["skeletons"] == [] and info["warpskin"] == {}
    text = format_info(info)
    assert f"{vertices} vertices" in text and f"{faces} faces" in text and "40 time samples (0..39)" in text


def test_skinned_asset_with_a_hierarchy(tmp_path):
    anim, skinning, skeleton = synthetic.creature(seed=0)
    path = write_usd(Decomposition(anim, skinning, skeleton, {"e_rms": 0.0, "bones": 14}), tmp_path / "rig.usda")
    info = stage_info(path)
    (mesh,) = info["meshes"]
    assert mesh["skeleton"] == "/creature/Skeleton" and mesh["time_samples"] == 0
    assert mesh["influences_per_vertex"] == skinning.max_influences
    used = (skinning.weights > 0).sum(axis=1)
    assert mesh["influences_used"] == {"max": int(used.max()), "mean": pytest.approx(float(used.mean()))}
    (skel,) = info["skeletons"]
    assert (skel["joints"], skel["roots"]) == (14, 1)
    depth = np.zeros(14, int)
    for j, p in enumerate(skeleton.parents):
        depth[j] = depth[p] + 1 if p >= 0 else 1
    assert skel["depth"] == depth.max()
    assert skel["joint_names"] == skeleton.joint_names
    assert skel["animation"] == "/creature/Skeleton/Animation" and skel["animation_time_samples"] == 40
    assert info["warpskin"]["bones"] == 14
    text = format_info(info)
    assert "skinned by /creature/Skeleton" in text and "14 joints" in text and "1 root" in text


def test_cli_text_json_quiet(tmp_path, capfd):
    rig = tmp_path / "tube_rig.usdc"
    assert cli.main(["decompose", str(TUBE), "-o", str(rig), "--bones", "4", "--max-influences", "2",
                     "--iterations", "2", "--quiet"]) == 0  # fmt: skip
    assert cli.main(["info", str(rig)]) == 0
    text = capfd.readouterr().out
    assert "no hierarchy (free joints)" in text and "warpskin report: " in text and "e_rms" in text

    assert cli.main(["info", str(rig), "--json"]) == 0
    captured = capfd.readouterr()
    (line,) = captured.out.splitlines()
    data = json.loads(line)
    assert data["skeletons"][0]["joints"] == 4 and data["meshes"][0]["influences_per_vertex"] == 2
    assert data["warpskin"]["bones"] == 4 and captured.err == ""

    assert cli.main(["info", str(TUBE), "--quiet"]) == 0
    assert capfd.readouterr().out == ""


def test_mesh_sequence(tmp_path, capfd):
    for k in range(3):
        (tmp_path / f"f{k}.obj").write_text(f"v 0 0 0\nv 1 0 {k}\nv 0 1 0\nv 1 1 1\nf 1 2 3\nf 2 4 3\n")
    info = stage_info(tmp_path, fps=30.0)
    (mesh,) = info["meshes"]
    assert (mesh["vertices"], mesh["faces"], mesh["time_samples"]) == (4, 2, 3)
    assert info["time_codes_per_second"] == 30.0 and info["format"] == "mesh sequence"
    assert cli.main(["info", str(tmp_path)]) == 0
    assert "4 vertices" in capfd.readouterr().out


def test_errors_are_one_line_exit_2(tmp_path, capfd):
    garbage = tmp_path / "garbage.usda"
    garbage.write_text("this is not a stage\n")
    cases = {
        str(tmp_path / "missing.usdc"): "file not found",
        str(garbage): "not a readable USD file",
        str(tmp_path / "notes.txt"): "unsupported input",
    }
    (tmp_path / "notes.txt").write_text("hello\n")
    for path, message in cases.items():
        assert cli.main(["info", path]) == 2
        captured = capfd.readouterr()
        assert message in one_error_line(captured.err) and captured.out == ""


def test_stage_without_meshes(tmp_path, capfd):
    (tmp_path / "empty.usda").write_text('#usda 1.0\n(\n    defaultPrim = "root"\n)\ndef Xform "root"\n{\n}\n')
    info = stage_info(tmp_path / "empty.usda")
    assert info["meshes"] == [] and info["start_time_code"] is None
    assert "no meshes" in format_info(info)


def test_info_reads_through_io_and_imports_no_pxr(tmp_path):
    # The pxr reading lives in warpskin.io.usd_info; info.py only dispatches and formats.
    for k in range(2):
        (tmp_path / f"f{k}.obj").write_text(f"v 0 0 0\nv 1 0 {k}\nv 0 1 0\nf 1 2 3\n")
    code = (
        "import sys; from warpskin.info import format_info, stage_info; "
        f"format_info(stage_info({str(tmp_path)!r})); "
        "assert 'pxr' not in sys.modules, 'a mesh sequence loaded pxr'; "
        f"format_info(stage_info({str(TUBE)!r})); assert 'warpskin.io.usd_info' in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    source = (ROOT / "warpskin" / "info.py").read_text()
    assert not re.search(r"^\s*(import|from)\s+pxr\b", source, re.MULTILINE)
