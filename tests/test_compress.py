"""Two-layer compression (``warpskin.compress``), its USD factors and the ``compress`` command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import warpskin
from warpskin import cli
from warpskin.compression import compress
from warpskin.errors import InputError
from warpskin.io.skinned import bake_points, load_skinned
from warpskin.io.twolayer import load_two_layer, write_two_layer
from warpskin.io import validation_errors, write_usd
from warpskin.model import Decomposition, Skinning
from warpskin import synthetic

ROOT = Path(__file__).resolve().parents[1]
DENSE = ROOT / "usd_samples" / "creature_dense.usdc"
PLAIN = ROOT / "usd_samples" / "creature.usdc"


@pytest.fixture(scope="module")
def dense_rig():
    return load_skinned(DENSE)


def compress_rig(rig: Decomposition, virtual_bones: int, **options) -> Decomposition:
    """A whole rig compressed as the pipeline does it: its animation and skeleton, D·A as weights."""
    anim = rig.animation
    two_layer, report = compress(rig.skinning, virtual_bones, faces=(anim.face_counts, anim.face_indices), **options)
    return Decomposition(anim, two_layer.skinning(), rig.skeleton, report, two_layer=two_layer)


@pytest.fixture(scope="module")
def compressed(dense_rig):
    return compress_rig(dense_rig, 24, iterations=40)


def exact_two_layer(virtual_count: int = 6, seed: int = 1):
    """The creature's mesh and motion with weights that are exactly D0·A0 (a chain of virtual bones along x)."""
    anim, truth, skeleton = synthetic.creature(seed=0)
    rng = np.random.default_rng(seed)
    b, n = truth.bone_count, anim.vertex_count
    d0 = np.zeros((b, virtual_count))
    for v in range(virtual_count):
        pick = rng.choice(b, 3, replace=False)
        d0[pick, v] = rng.dirichlet(np.ones(3))
    x = anim.rest[:, 0]
    s = (x - x.min()) / (x.max() - x.min()) * (virtual_count - 1)
    lo = np.clip(np.floor(s).astype(int), 0, virtual_count - 2)
    f = s - lo
    a0 = np.zeros((n, virtual_count))
    a0[np.arange(n), lo] = 1.0 - f
    a0[np.arange(n), lo + 1] = f
    w = a0 @ d0.T
    k = int((w > 0).sum(axis=1).max())
    order = np.argsort(-w, axis=1, kind="stable")[:, :k]
    weights = np.take_along_axis(w, order, axis=1)
    skinning = Skinning(anim.rest, np.where(weights > 0, order, 0).astype(np.int32), weights, truth.transforms)
    anim.frames = skinning.skin().astype(np.float32)
    return Decomposition(anim, skinning, skeleton), w


@pytest.mark.parametrize("metric, iterations", [("weights", 100), ("deformation", 300)])
def test_recovers_an_exactly_two_layer_weight_matrix(metric, iterations):
    rig, w = exact_two_layer()
    result = compress_rig(rig, 6, iterations=iterations, tolerance=0.0, metric=metric)
    assert result.report.e_rms < 1e-3
    if metric == "weights":
        np.testing.assert_allclose(result.two_layer.dense_weights(), w, atol=1e-4)


def test_factors_are_affine_and_two_per_vertex(dense_rig, compressed):
    tl = compressed.two_layer
    n, b = dense_rig.skinning.vertex_count, dense_rig.skinning.bone_count
    assert tl.dictionary.shape == (b, 24)
    assert tl.indices.shape == (n, 2) and tl.coefficients.shape == (n, 2)
    assert (tl.indices[:, 0] != tl.indices[:, 1]).all()
    assert ((tl.indices >= 0) & (tl.indices < 24)).all()
    np.testing.assert_allclose(tl.coefficients.sum(axis=1), 1.0, atol=1e-12)
    assert tl.dictionary.min() >= 0.0
    np.testing.assert_allclose(tl.dictionary.sum(axis=0), 1.0, atol=1e-12)
    product = tl.dense_weights()
    assert product.min() >= -1e-12  # valid UsdSkel weights
    np.testing.assert_allclose(product.sum(axis=1), 1.0, atol=1e-12)
    # The default cap: the input's most influences + 1 master bones per virtual bone.
    cap = int((dense_rig.skinning.weights > 0).sum(axis=1).max()) + 1
    assert (np.count_nonzero(tl.dictionary, axis=0) <= cap).all()
    assert compressed.report.card_two_layer == np.count_nonzero(tl.dictionary) + 2 * n
    # The ordinary weights written to USD are exactly D·A.
    np.testing.assert_allclose(compressed.skinning.dense_weights(), product, atol=1e-12)


def test_rigid_motion_stays_exact(compressed):
    tl = compressed.two_layer
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    m = np.eye(4)
    m[:3, :3] = q
    m[:3, 3] = rng.normal(size=3)
    moved = type(tl)(tl.rest, tl.dictionary, tl.indices, tl.coefficients, np.tile(m, (2, tl.bone_count, 1, 1)))
    expected = tl.rest @ q.T + m[:3, 3]
    np.testing.assert_allclose(moved.skin()[1], expected, atol=1e-10)


def test_error_against_the_rig_and_more_virtual_bones_help(dense_rig, compressed):
    rig_frames = dense_rig.skinning.skin()
    diag = dense_rig.animation.bbox_diagonal()
    mine = warpskin.metrics.e_rms(rig_frames, compressed.two_layer.skin(), diag)
    assert compressed.report.e_rms == pytest.approx(mine, rel=1e-4)
    assert compressed.report.history[-1] <= compressed.report.history[0]
    fewer = compress_rig(dense_rig, 8, iterations=40)
    assert fewer.report.e_rms > compressed.report.e_rms


def test_dictionary_influences_cap_and_no_extrapolation(dense_rig):
    result = compress_rig(dense_rig, 12, iterations=15, dictionary_influences=2, extrapolate=False)
    tl = result.two_layer
    assert (np.count_nonzero(tl.dictionary, axis=0) <= 2).all()
    assert tl.coefficients.min() >= 0.0
    assert result.skinning.max_influences <= 4  # at most 2 + 2 master bones per vertex


def test_bad_options():
    rig, _ = exact_two_layer()
    with pytest.raises(InputError, match="at least 2"):
        compress_rig(rig, 1)
    with pytest.raises(InputError, match="only"):
        compress_rig(rig, rig.skinning.vertex_count + 1)
    with pytest.raises(ValueError, match="metric"):
        compress_rig(rig, 4, metric="colour")


def test_usd_round_trip(tmp_path, dense_rig, compressed):
    path = write_two_layer(compressed, tmp_path / "two_layer.usda")
    assert validation_errors(path) == []
    back = load_two_layer(path)
    tl = compressed.two_layer
    np.testing.assert_array_equal(back.indices, tl.indices)
    np.testing.assert_allclose(back.coefficients, tl.coefficients, atol=1e-6)
    np.testing.assert_allclose(back.dictionary, tl.dictionary, atol=1e-6)
    diag = dense_rig.animation.bbox_diagonal()
    np.testing.assert_allclose(back.skin(), tl.skin(), atol=1e-5 * diag)
    # Any UsdSkel consumer (here OpenUSD's own skinning) plays the two-layer model.
    _, baked = bake_points(path, dense_rig.animation.time_codes)
    np.testing.assert_allclose(baked, tl.skin(), atol=1e-5 * diag)
    # A rig without the factors.
    plain = write_usd(dense_rig, tmp_path / "plain.usda")
    with pytest.raises(InputError, match="no two-layer factors"):
        load_two_layer(plain)
    with pytest.raises(ValueError, match="no two-layer factors"):
        write_two_layer(dense_rig, tmp_path / "nope.usda")
    assert not (tmp_path / "nope.usda").exists()


def test_public_api(dense_rig):
    # The function, from warpskin.compression (no module of the same name hides it).
    two_layer, report = warpskin.compress(dense_rig.skinning, 4, iterations=2)
    assert two_layer.virtual_bone_count == 4 and report.virtual_bones == 4
    assert warpskin.load_two_layer is load_two_layer
    assert warpskin.write_two_layer is write_two_layer
    assert warpskin.TwoLayer is type(two_layer)


def test_cli(tmp_path, capsys):
    out = tmp_path / "c.usdc"
    report = tmp_path / "r.json"
    argv = ["compress", str(DENSE), "-o", str(out), "--virtual-bones", "12", "--iterations", "10"]
    code = cli.main([*argv, "--report", str(report), "--json"])
    assert code == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["virtual_bones"] == 12 and printed["output"] == str(out)
    figures = json.loads(report.read_text())
    keys = ("e_rms", "max_error", "card_two_layer", "card_weights", "virtual_bones", "history", "seconds", "device")
    assert set(keys) <= set(figures)
    assert load_two_layer(out).virtual_bone_count == 12


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--virtual-bones", "1"], "at least 2"),
        (["--virtual-bones", "4", "--iterations", "0"], "--iterations"),
        (["--virtual-bones", "4", "--dictionary-influences", "0"], "--dictionary-influences"),
    ],
)
def test_cli_bad_options(tmp_path, capsys, argv, message):
    out = tmp_path / "c.usda"
    assert cli.main(["compress", str(DENSE), "-o", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warpskin: error:") and message in err[0]
    assert not out.exists()


def test_cli_plain_animation_is_refused(tmp_path, capsys):
    out = tmp_path / "c.usda"
    assert cli.main(["compress", str(PLAIN), "-o", str(out), "--virtual-bones", "4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no mesh bound to a skeleton" in err[0]
    assert not out.exists()
