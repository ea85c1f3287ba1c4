"""``warpskin evaluate`` and :mod:`warpskin.evaluate`: agreement with decompose, pictures, errors.

One small decomposition of the tube sample (module scope) is judged again by
UsdSkel's own skinning; the generator's true rigs give results with a
hierarchy and a near-zero error.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pxr import Usd

from warpskin import cli, synthetic
from warpskin.errors import InputError
from warpskin.evaluate import compare, evaluate, load_reference, match_time_codes
from warpskin.io import load_animation, write_animation, write_usd
from warpskin.model import Decomposition, Skeleton, Skinning
from warpskin.render import png_size, render_error_and_bones

from test_io_usd import author_mesh, random_points, save, two_mesh_stage

ROOT = Path(__file__).resolve().parents[1]
TUBE = ROOT / "usd_samples" / "tube.usdc"
CREATURE = ROOT / "usd_samples" / "creature.usdc"
FAST = ["--bones", "4", "--max-influences", "2", "--iterations", "4"]


def one_error_line(err: str) -> str:
    lines = err.splitlines()
    assert len(lines) == 1, f"expected one stderr line, got: {err!r}"
    assert lines[0].startswith("warpskin: error:") and "Traceback" not in err
    return lines[0]


@pytest.fixture(scope="module")
def tube_rig(tmp_path_factory):
    """The tube decomposed by the CLI: (rig path, decompose's report)."""
    folder = tmp_path_factory.mktemp("tube")
    rig, report = folder / "tube_rig.usdc", folder / "report.json"
    assert cli.main(["decompose", str(TUBE), "-o", str(rig), *FAST, "--report", str(report), "--quiet"]) == 0
    return rig, json.loads(report.read_text())


@pytest.fixture(scope="module")
def true_tube_rig(tmp_path_factory):
    """The generator's own tube rig (a 4-joint chain) as a UsdSkel asset."""
    anim, skinning, skeleton = synthetic.tube(seed=0)
    path = tmp_path_factory.mktemp("true") / "tube_true.usda"
    write_usd(Decomposition(anim, skinning, skeleton, {}), path)
    return path, skeleton


# -------------------------------------------------- agreement with decompose


def test_evaluate_agrees_with_decompose_report(tube_rig):
    rig, report = tube_rig
    ev = evaluate(TUBE, rig)
    assert (ev.vertex_count, ev.frame_count) == (report["vertices"], report["frames"])
    # decompose measures its own float32 model; evaluate what UsdSkel plays from the file.
    assert ev.e_rms == pytest.approx(report["e_rms"], rel=1e-3, abs=1e-4)
    assert ev.max_error == pytest.approx(report["max_error"], rel=1e-3, abs=1e-3)
    np.testing.assert_allclose(ev.frame_e_rms, report["frame_e_rms"], rtol=1e-3, atol=1e-4)
    # The per-vertex map is the same error spread over vertices.
    assert np.sqrt(np.mean(ev.vertex_error**2)) == pytest.approx(ev.e_rms, rel=1e-9)
    worst = ev.worst_frames(3)
    assert [e for _, e in worst] == sorted((e for _, e in worst), reverse=True)
    assert worst[0][1] == pytest.approx(ev.frame_e_rms.max())


def test_cli_json_and_text(tube_rig, capfd):
    rig, report = tube_rig
    assert cli.main(["evaluate", str(TUBE), str(rig), "--json", "--worst", "3"]) == 0
    captured = capfd.readouterr()
    assert captured.err == ""
    (line,) = captured.out.splitlines()
    data = json.loads(line)
    assert data["e_rms"] == pytest.approx(report["e_rms"], rel=1e-3, abs=1e-4)
    assert {"max_error", "max_error_vertex", "max_error_time_code", "vertices", "frames", "seconds"} <= set(data)
    assert len(data["worst_frames"]) == 3 and len(data["frame_e_rms"]) == len(data["time_codes"]) == 40
    assert data["worst_frames"][0]["time_code"] in data["time_codes"]

    assert cli.main(["evaluate", str(TUBE), str(rig)]) == 0
    out = capfd.readouterr().out.splitlines()
    assert out[0].startswith("warpskin: E_RMS ") and "max error" in out[0]
    assert out[1].startswith("warpskin: worst frames (time code: E_RMS): ")

    assert cli.main(["evaluate", str(TUBE), str(rig), "--quiet"]) == 0
    assert capfd.readouterr().out == ""


def test_report_file(tube_rig, tmp_path, capfd):
    rig, _ = tube_rig
    report = tmp_path / "eval.json"
    assert cli.main(["evaluate", str(TUBE), str(rig), "--report", str(report), "--quiet"]) == 0
    data = json.loads(report.read_text())
    assert data["frames"] == 40 and data["result"] == str(rig)


def test_reference_is_an_animation_else_a_rig(true_tube_rig, tmp_path):
    path, _ = true_tube_rig
    rig_mesh = load_reference(path).mesh_path
    anim = load_reference(path, mesh=rig_mesh, rest_frame=3)  # a named static mesh: the rig's skinned points
    assert anim.mesh_path == rig_mesh and anim.frame_count == 40
    np.testing.assert_array_equal(anim.rest, anim.frames[3])
    assert load_reference(TUBE).frame_count == 40
    stage = Usd.Stage.CreateInMemory()
    author_mesh(stage, "/still", {}, default=random_points())
    with pytest.raises(InputError, match="no animated mesh"):  # neither: load_animation says why
        load_reference(save(stage, tmp_path / "still.usda"))
    with pytest.raises(InputError, match="rest frame 40 is out of range"):
        load_reference(path, rest_frame=40)


def test_in_memory_decomposition_and_rig_against_rig(true_tube_rig):
    anim, skinning, skeleton = synthetic.tube(seed=0)
    ev = evaluate(anim, Decomposition(anim, skinning, skeleton, {}))
    assert ev.e_rms < 1e-4
    # A UsdSkel asset as ANIMATION: its skinned points are the reference.
    path, _ = true_tube_rig
    ev = evaluate(path, path)
    assert ev.e_rms < 1e-4 and ev.frame_count == anim.frame_count  # float32 skinning both ways


# ------------------------------------------------------------------- pictures


def test_plot_and_render_write_pngs_of_the_size_asked(tube_rig, tmp_path, capfd):
    rig, _ = tube_rig
    curve, view = tmp_path / "curve.png", tmp_path / "view.png"
    argv = ["evaluate", str(TUBE), str(rig), "--plot", str(curve), "--render", str(view), "--quiet"]
    assert cli.main(argv) == 0, capfd.readouterr().err
    for path in (curve, view):
        assert path.stat().st_size > 10_000
        assert png_size(path) == (1600, 800)
    assert cli.main([*argv, "--size", "640x480"]) == 0
    assert png_size(curve) == png_size(view) == (640, 480)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["curve.png", "view.png"]  # no temporary files left


def test_render_draws_a_hierarchy(true_tube_rig, tmp_path):
    path, skeleton = true_tube_rig
    ev = evaluate(TUBE, path)
    assert ev.e_rms < 1e-3
    np.testing.assert_allclose(ev.joint_positions(), skeleton.bind_transforms[:, :3, 3], atol=1e-9)
    assert (ev.rig.skeleton.parents >= 0).any()
    out = ev.render(tmp_path / "rig.png", size=(800, 400))
    assert png_size(out) == (800, 400) and out.stat().st_size > 5_000


def test_joints_follow_a_rest_pose_in_other_units():
    anim, skinning, skeleton = synthetic.tube(seed=0)
    # RESULT's skeleton space is the animation's, scaled and moved.
    scale, offset = 2.5, np.array([1.0, -2.0, 0.5])
    moved = Skinning(skinning.rest * scale + offset, skinning.indices, skinning.weights, skinning.transforms)
    bind = skeleton.bind_transforms.copy()
    bind[:, :3, 3] = bind[:, :3, 3] * scale + offset
    rig = Decomposition(anim, moved, Skeleton(skeleton.joint_names, skeleton.parents, bind), {})
    ev = compare(anim, anim.frames, rig=rig)
    np.testing.assert_allclose(ev.joint_positions(), skeleton.bind_transforms[:, :3, 3], atol=1e-6)


def test_render_functions_on_arrays(tmp_path):
    anim, skinning, skeleton = synthetic.tube(seed=0)
    from warpskin.animation import triangulate

    error = np.linspace(0.0, 2.0, anim.vertex_count)
    dominant = skinning.indices[np.arange(anim.vertex_count), skinning.weights.argmax(axis=1)]
    out = render_error_and_bones(
        tmp_path / "a.png", anim.rest, triangulate(anim.face_counts, anim.face_indices), error, dominant,
        joints=skeleton.bind_transforms[:, :3, 3], parents=skeleton.parents, up_axis="Z", size=(400, 300),
    )  # fmt: skip
    assert png_size(out) == (400, 300)
    # No faces: points are drawn; no bones: the heat map alone.
    out = render_error_and_bones(tmp_path / "b.png", anim.rest, np.zeros((0, 3), int), error, size=(300, 300))
    assert png_size(out) == (300, 300)


# --------------------------------------------------------------------- errors


def test_time_code_matching():
    np.testing.assert_array_equal(match_time_codes([1.0, 2.0, 3.0], [3.0, 2.0, 1.0 + 1e-9, 0.0], "r"), [2, 1, 0])
    with pytest.raises(InputError, match=r"lacks 1 of the animation's 3 time codes \(3.5\)"):
        match_time_codes([1.0, 2.0, 3.5], [0.0, 1.0, 2.0, 3.0], "r")
    with pytest.raises(InputError, match="no animated"):
        match_time_codes([1.0], [], "r")


def test_compare_shapes_must_match():
    anim = load_animation(TUBE)
    with pytest.raises(InputError, match="poses of shape"):
        compare(anim, anim.frames[:-1])


def error_cases(tmp_path: Path, rig: Path) -> dict[str, tuple[list[str], str]]:
    shifted = load_animation(TUBE)
    shifted.time_codes = shifted.time_codes + 0.5
    late = write_animation(shifted, tmp_path / "late.usdc")
    return {
        "vertex counts": (
            ["evaluate", str(CREATURE), str(rig)],
            "RESULT's mesh has 300 points but the animation's has 1808",
        ),
        "time codes": (["evaluate", str(late), str(rig)], "RESULT lacks 40 of the animation's 40 time codes"),
        "not skinned": (["evaluate", str(TUBE), str(TUBE)], "no mesh bound to a skeleton"),
        "missing result": (["evaluate", str(TUBE), str(tmp_path / "nope.usda")], "file not found"),
        "missing animation": (["evaluate", str(tmp_path / "nope.usdc"), str(rig)], "file not found"),
        "plot extension": (
            ["evaluate", str(TUBE), str(rig), "--plot", str(tmp_path / "c.jpg")],
            "unsupported output format",
        ),
        "render folder": (
            ["evaluate", str(TUBE), str(rig), "--render", str(tmp_path / "no" / "v.png")],
            "does not exist",
        ),
        "same outputs": (
            ["evaluate", str(TUBE), str(rig), "--plot", str(tmp_path / "a.png"), "--render", str(tmp_path / "a.png")],
            "overwrite",
        ),
        "worst": (["evaluate", str(TUBE), str(rig), "--worst", "-1"], "--worst must be at least 0"),
        "vmax": (["evaluate", str(TUBE), str(rig), "--vmax", "0"], "--vmax must be positive"),
        "several meshes": (["evaluate", str(two_mesh_stage(tmp_path)), str(rig)], "choose one with --mesh"),
    }


@pytest.mark.parametrize(
    "case",
    ["vertex counts", "time codes", "not skinned", "missing result", "missing animation", "plot extension",
     "render folder", "same outputs", "worst", "vmax", "several meshes"],
)  # fmt: skip
def test_errors_are_one_line_exit_2(tube_rig, tmp_path, capfd, case):
    rig, _ = tube_rig
    argv, message = error_cases(tmp_path, rig)[case]
    before = set(tmp_path.iterdir())
    assert cli.main([*argv, "--plot", str(tmp_path / "never.png")] if "--plot" not in argv else argv) == 2
    captured = capfd.readouterr()
    assert message in one_error_line(captured.err)
    assert captured.out == ""
    assert set(tmp_path.iterdir()) == before  # no picture of a failed run


def test_bad_size_is_a_usage_error(tube_rig, capfd):
    rig, _ = tube_rig
    with pytest.raises(SystemExit) as info:
        cli.main(["evaluate", str(TUBE), str(rig), "--size", "big"])
    assert info.value.code == 2
    assert "WIDTHxHEIGHT" in one_error_line(capfd.readouterr().err)


def test_evaluate_needs_no_warp(tube_rig, tmp_path):
    rig, _ = tube_rig
    argv = ["evaluate", str(TUBE), str(rig), "--render", str(tmp_path / "v.png"), "--quiet"]
    code = (
        "import sys\n"
        "from warpskin import cli\n"
        f"rc = cli.main({argv!r})\n"
        "assert 'warp' not in sys.modules, 'evaluate imported warp'\n"
        "sys.exit(rc)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "WARPSKIN_DEBUG"}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    assert png_size(tmp_path / "v.png") == (1600, 800)

