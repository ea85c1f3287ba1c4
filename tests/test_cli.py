"""The ``warpskin`` command line: outputs, report, one-line errors and exit codes.

Mostly in-process through ``cli.main(argv)`` (fd-level capture, so native
output would be seen too); once through ``python -m warpskin`` to prove the
entry point.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import warp as wp
from pxr import Usd, UsdSkel

from warpskin import cli
from warpskin.io import validation_errors

ROOT = Path(__file__).resolve().parents[1]
TUBE = ROOT / "usd_samples" / "tube.usdc"
CONTRACT_KEYS = {"e_rms", "max_error", "vertices", "frames", "bones", "max_influences", "iterations", "seconds", "device"}
FAST = ["--bones", "4", "--max-influences", "2", "--iterations", "4"]


def listing(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def one_error_line(err: str) -> str:
    lines = err.splitlines()
    assert len(lines) == 1, f"expected one stderr line, got: {err!r}"
    assert lines[0].startswith("warpskin: error:"), lines[0]
    assert "Traceback" not in err
    return lines[0]


# --------------------------------------------------------------------- success


def test_decompose_writes_a_valid_stage_and_report(tmp_path, capfd):
    out, report = tmp_path / "tube_rig.usda", tmp_path / "report.json"
    rc = cli.main(["decompose", str(TUBE), "-o", str(out), *FAST, "--report", str(report), "--quiet"])
    captured = capfd.readouterr()
    assert rc == 0, captured.err
    assert captured.out == "" and captured.err == ""  # --quiet
    assert listing(tmp_path) == {"tube_rig.usda", "report.json"}  # no temporary files left behind
    assert validation_errors(out) == []
    stage = Usd.Stage.Open(str(out))
    assert stage.GetDefaultPrim().IsA(UsdSkel.Root)
    data = json.loads(report.read_text())
    assert CONTRACT_KEYS <= set(data)
    assert (data["vertices"], data["frames"], data["bones"], data["max_influences"]) == (300, 40, 4, 2)
    assert 1 <= data["iterations"] <= 4 and data["device"] == "cpu"
    assert 0.0 <= data["e_rms"] < 0.5 and data["max_error"] >= data["e_rms"]
    assert data["output"] == str(out) and data["input"] == str(TUBE)


def test_keep_rest_writes_the_input_rest_points_and_the_default_fits_them(tmp_path, capfd):
    from pxr import UsdGeom

    from warpskin.io import load_animation

    rest = load_animation(TUBE).rest
    points = {}
    for flags in ([], ["--keep-rest"]):
        out, report = tmp_path / f"rig{len(flags)}.usdc", tmp_path / f"report{len(flags)}.json"
        argv = ["decompose", str(TUBE), "-o", str(out), "--bones", "3", "--max-influences", "2", "--iterations", "6"]
        assert cli.main([*argv, *flags, "--report", str(report), "--quiet"]) == 0, capfd.readouterr().err
        stage = Usd.Stage.Open(str(out))
        mesh = next(UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
        points[bool(flags)] = (np.asarray(mesh.GetPointsAttr().Get(), np.float64), json.loads(report.read_text()))
    kept, kept_report = points[True]
    fitted, fitted_report = points[False]
    np.testing.assert_array_equal(kept, rest.astype(np.float32))
    assert "rest_shift" not in kept_report and fitted_report["rest_shift"] > 0.0
    assert fitted_report["e_rms"] < kept_report["e_rms"]  # too few bones: the fitted rest takes up some slack
    assert not np.array_equal(fitted, kept)


def test_summary_line_by_default_and_json_with_json(tmp_path, capfd):
    rc = cli.main(["decompose", str(TUBE), "-o", str(tmp_path / "a.usdc"), *FAST])
    captured = capfd.readouterr()
    assert rc == 0
    (line,) = captured.out.splitlines()
    assert line.startswith("warpskin: E_RMS ") and line.endswith(str(tmp_path / "a.usdc"))
    assert "Traceback" not in captured.err

    rc = cli.main(["decompose", str(TUBE), "-o", str(tmp_path / "b.usdc"), *FAST, "--json"])
    captured = capfd.readouterr()
    assert rc == 0
    (line,) = captured.out.splitlines()
    data = json.loads(line)
    assert CONTRACT_KEYS <= set(data)
    assert data["output"] == str(tmp_path / "b.usdc") and data["bones"] == 4
    assert captured.err == ""  # no progress bar with --json


def test_output_replaces_an_existing_file(tmp_path, capfd):
    out = tmp_path / "rig.usdc"
    out.write_bytes(b"old")
    assert cli.main(["decompose", str(TUBE), "-o", str(out), *FAST, "--quiet"]) == 0
    assert validation_errors(out) == []
    assert listing(tmp_path) == {"rig.usdc"}


# ---------------------------------------------------------------------- errors


def error_cases(tmp_path: Path) -> dict[str, tuple[list[str], str]]:
    local = tmp_path / "in.usdc"
    shutil.copy(TUBE, local)
    garbage = tmp_path / "garbage.usda"
    garbage.write_text("this is not a stage\n")
    out = str(tmp_path / "out.usda")
    return {
        "missing input": (["decompose", str(tmp_path / "missing.usdc"), "-o", out], "file not found"),
        "not a stage": (["decompose", str(garbage), "-o", out], "not a readable USD file"),
        "missing folder": (["decompose", str(local), "-o", str(tmp_path / "nowhere" / "out.usda")], "does not exist"),
        "output is input": (["decompose", str(local), "-o", str(local)], "overwrite the input"),
        "output extension": (["decompose", str(local), "-o", str(tmp_path / "out.obj")], "unsupported output format"),
        "zero bones": (["decompose", str(local), "-o", out, "--bones", "0"], "--bones must be at least 1"),
        "zero influences": (["decompose", str(local), "-o", out, "--max-influences", "0"], "--max-influences"),
        "zero iterations": (["decompose", str(local), "-o", out, "--iterations", "0"], "--iterations"),
        "too many bones": (["decompose", str(local), "-o", out, "--bones", "301"], "only 300 vertices"),
        "report extension": (["decompose", str(local), "-o", out, "--report", str(tmp_path / "r.txt")], "unsupported output format"),
        "report folder": (["decompose", str(local), "-o", out, "--report", str(tmp_path / "no" / "r.json")], "does not exist"),
        "unknown device": (["decompose", str(local), "-o", out, "--device", "tpu"], "unknown device"),
    }


CASE_NAMES = [
    "missing input", "not a stage", "missing folder", "output is input", "output extension", "zero bones",
    "zero influences", "zero iterations",
    "too many bones",
    "report extension", "report folder", "unknown device",
]


@pytest.mark.parametrize("case", CASE_NAMES)
def test_errors_are_one_line_exit_2_and_write_nothing(tmp_path, capfd, case):
    argv, message = error_cases(tmp_path)[case]
    before = listing(tmp_path)
    input_bytes = (tmp_path / "in.usdc").read_bytes()
    rc = cli.main(argv)
    captured = capfd.readouterr()
    assert rc == 2
    assert message in one_error_line(captured.err)
    assert captured.out == ""
    assert listing(tmp_path) == before
    assert (tmp_path / "in.usdc").read_bytes() == input_bytes


def test_too_many_bones_shows_one_line_on_a_terminal(tmp_path, capfd):
    # What a terminal shows (the text after the last carriage return of each line) is one line.
    out = tmp_path / "out.usda"
    rc = cli.main(["decompose", str(TUBE), "-o", str(out), "--bones", "301"])
    captured = capfd.readouterr()
    assert rc == 2
    shown = [line.rsplit("\r", 1)[-1] for line in captured.err.split("\n")]
    shown = [line for line in shown if line.strip()]
    assert len(shown) == 1 and shown[0].startswith("warpskin: error: 301 bones asked for")
    assert not out.exists()


@pytest.mark.skipif(wp.is_cuda_available(), reason="a CUDA GPU is present: --device cuda:0 is valid here")
def test_cuda_device_without_gpu(tmp_path, capfd):
    out = tmp_path / "out.usda"
    rc = cli.main(["decompose", str(TUBE), "-o", str(out), "--device", "cuda:0"])
    captured = capfd.readouterr()
    assert rc == 2
    assert "no CUDA GPU" in one_error_line(captured.err)
    assert not out.exists() and listing(tmp_path) == set()


@pytest.mark.parametrize("argv", [["decompose", "--bones", "four"], ["decompose"], ["frobnicate"], ["decompose", "x.usd", "-o", "y.usd", "--no-such-flag"]])
def test_usage_errors_exit_2_with_one_line(capfd, argv):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    assert exit_info.value.code == 2
    one_error_line(capfd.readouterr().err)


def test_no_command_prints_help_and_returns_2(capfd):
    assert cli.main([]) == 2
    assert "decompose" in capfd.readouterr().err


# ------------------------------------------------------------------------ help


def test_help_explains_the_commands_and_options(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--help"])
    assert exit_info.value.code == 0
    top = capsys.readouterr().out
    assert "usage: warpskin" in top and "decompose" in top and "UsdSkel" in top

    with pytest.raises(SystemExit) as exit_info:
        cli.main(["decompose", "--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    for option in ("--output", "--bones", "--max-influences", "--iterations", "--tolerance", "--seed", "--device", "--report", "--json", "--quiet"):
        assert option in text, option
    assert "E_RMS" in text


def test_version(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip().startswith("warpskin ")


# ------------------------------------------------------------- the entry point


def run_module(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env.pop("WARPSKIN_DEBUG", None)
    return subprocess.run(
        [sys.executable, "-m", "warpskin", *args], capture_output=True, text=True, env=env, timeout=300, cwd=ROOT
    )


def test_python_m_warpskin_runs_decompose(tmp_path):
    out = tmp_path / "rig.usdc"
    done = run_module("decompose", str(TUBE), "-o", str(out), *FAST, "--json")
    assert done.returncode == 0, done.stderr
    (line,) = done.stdout.splitlines()
    assert CONTRACT_KEYS <= set(json.loads(line))
    assert done.stderr == ""
    assert validation_errors(out) == []

    failed = run_module("decompose", str(tmp_path / "missing.usdc"), "-o", str(tmp_path / "x.usda"))
    assert failed.returncode == 2
    assert "file not found" in one_error_line(failed.stderr)
    assert failed.stdout == ""
