"""Weight reduction (``warpskin.reduce_weights``) and the ``reduce`` command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import warpskin
from warpskin import cli, synthetic
from warpskin.errors import InputError
from warpskin.io.skinned import load_skinned
from warpskin.io import validation_errors, write_usd
from warpskin.model import Decomposition, Skinning
from warpskin.compression import reduce_weights, truncate

ROOT = Path(__file__).resolve().parents[1]
DENSE = ROOT / "usd_samples" / "creature_dense.usdc"


@pytest.fixture(scope="module")
def dense_rig():
    return load_skinned(DENSE)


def vertex_errors(rig: Decomposition, indices: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per vertex, the squared distance to the rig's own poses summed over frames (numpy)."""
    sk = rig.skinning
    mine = Skinning(sk.rest, indices, weights, sk.transforms).skin()
    return ((mine - sk.skin()) ** 2).sum(axis=(0, 2))


def reduce_rig(rig: Decomposition, k: int) -> Decomposition:
    """A whole rig reduced as the pipeline does it: the rig's animation and skeleton, new skinning."""
    skinning, report = reduce_weights(rig.skinning, k)
    return Decomposition(rig.animation, skinning, rig.skeleton, report)


def creature_rig(k: int) -> Decomposition:
    """The synthetic creature's true rig (at most 2 bones per vertex, K slots)."""
    anim, truth, skeleton = synthetic.creature(seed=0, max_influences=k)
    return Decomposition(anim, truth, skeleton)


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_never_worse_than_truncation_on_the_sample(dense_rig, k):
    result = reduce_rig(dense_rig, k)
    rep = result.report
    sk = result.skinning
    assert sk.max_influences == k
    assert (sk.weights >= 0.0).all()
    np.testing.assert_allclose(sk.weights.sum(axis=1), 1.0, atol=1e-12)
    assert rep.e_rms <= rep.truncation_e_rms + 1e-9
    # Vertex by vertex, not only on average.
    t_idx, t_w = truncate(dense_rig.skinning.indices, dense_rig.skinning.weights, k)
    mine = vertex_errors(dense_rig, sk.indices, sk.weights)
    base = vertex_errors(dense_rig, t_idx, t_w)
    assert (mine <= base * (1 + 1e-6) + 1e-9 * dense_rig.animation.bbox_diagonal() ** 2).all()
    if k < 4:
        assert rep.e_rms < 0.95 * rep.truncation_e_rms
    # Bones and transforms are kept.
    np.testing.assert_array_equal(sk.transforms, dense_rig.skinning.transforms)
    assert rep.input_max_influences == 8 and rep.bones == 14


def test_error_is_against_the_rig_deformation(dense_rig):
    result = reduce_rig(dense_rig, 3)
    diag = dense_rig.animation.bbox_diagonal()
    expected = warpskin.metrics.e_rms(dense_rig.skinning.skin(), result.skinning.skin(), diag)
    assert result.report.e_rms == pytest.approx(expected, rel=1e-4)


def test_nothing_to_reduce_keeps_the_weights():
    rig = creature_rig(4)  # two bones per vertex at most
    result = reduce_rig(rig, 2)
    assert result.report.e_rms < 1e-4
    np.testing.assert_allclose(result.skinning.dense_weights(), rig.skinning.dense_weights(), atol=1e-12)
    wider = reduce_rig(rig, 6)
    assert wider.skinning.max_influences == 4
    assert wider.report.e_rms < 1e-4


def test_reduce_to_one_bone_is_the_best_single_bone():
    rig = creature_rig(2)
    result = reduce_rig(rig, 1)
    sk = rig.skinning
    assert result.skinning.max_influences == 1
    np.testing.assert_array_equal(result.skinning.weights[:, 0], 1.0)
    # The chosen bone is the better of the vertex's two for its trajectory.
    errs = np.stack([vertex_errors(rig, sk.indices[:, s : s + 1], np.ones((sk.vertex_count, 1))) for s in range(2)], 1)
    mine = vertex_errors(rig, result.skinning.indices, result.skinning.weights)
    np.testing.assert_allclose(mine, errs.min(axis=1), rtol=1e-6, atol=1e-9)


def test_bad_rigs_and_options(dense_rig):
    with pytest.raises(InputError, match="at least 1"):
        reduce_rig(dense_rig, 0)
    sk = dense_rig.skinning
    doubled = Skinning(sk.rest, sk.indices, sk.weights * 2.0, sk.transforms)
    with pytest.raises(InputError, match="sum to"):
        reduce_weights(doubled, 2)
    nan = sk.transforms.copy()
    nan[0, 0, 0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        broken = Skinning(sk.rest, sk.indices, sk.weights, nan)
        reduce_weights(broken, 2)


def test_usd_output_plays_the_reduced_rig(tmp_path, dense_rig):
    result = reduce_rig(dense_rig, 4)
    path = write_usd(result, tmp_path / "k4.usda")
    assert validation_errors(path) == []
    back = load_skinned(path)
    assert back.skinning.max_influences == 4
    diag = dense_rig.animation.bbox_diagonal()
    np.testing.assert_allclose(back.animation.frames, result.skinning.skin(), atol=1e-5 * diag)


def test_cli(tmp_path, capsys):
    out = tmp_path / "k3.usdc"
    report = tmp_path / "r.json"
    argv = ["reduce", str(DENSE), "-o", str(out), "--max-influences", "3", "--report", str(report), "--json"]
    assert cli.main(argv) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["max_influences"] == 3 and printed["e_rms"] <= printed["truncation_e_rms"]
    figures = json.loads(report.read_text())
    for key in ("e_rms", "max_error", "truncation_e_rms", "truncation_max_error", "vertices", "frames", "seconds"):
        assert key in figures
    assert load_skinned(out).skinning.max_influences == 3
    assert cli.main(["reduce", str(DENSE), "-o", str(out), "--max-influences", "2"]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("warpskin: E_RMS") and "truncation" in line


def test_cli_errors(tmp_path, capsys):
    out = tmp_path / "k.usda"
    assert cli.main(["reduce", str(DENSE), "-o", str(out), "--max-influences", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--max-influences" in err[0]
    assert cli.main(["reduce", str(ROOT / "usd_samples" / "tube.usdc"), "-o", str(out), "--max-influences", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no mesh bound to a skeleton" in err[0]
    assert not out.exists()
