"""Reading UsdSkel assets back: load_skinned and bake_points against the model written."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdSkel, Vt

import warpskin.io.twolayer as twolayer_io
from warpskin.errors import InputError
from warpskin.io import load_two_layer, validation_errors, write_animation, write_two_layer, write_usd
from warpskin.io.skinned import bake_points, load_skinned
from warpskin.model import Decomposition, TwoLayer

from test_io_usd import make_animation, random_decomposition


@pytest.mark.parametrize("kind", ["free", "chain"])
def test_load_skinned_gives_back_the_model(tmp_path, kind):
    result = random_decomposition(kind, seed=3)
    path = write_usd(result, tmp_path / "rig.usda")
    back = load_skinned(path)
    diag = result.animation.bbox_diagonal()
    expected = result.skinning.skin()
    np.testing.assert_allclose(back.animation.frames, expected, atol=1e-5 * diag)
    np.testing.assert_array_equal(back.animation.time_codes, result.animation.time_codes)
    np.testing.assert_array_equal(back.skeleton.parents, result.skeleton.parents)
    np.testing.assert_allclose(back.skeleton.bind_transforms, result.skeleton.bind_transforms, atol=1e-9)
    np.testing.assert_allclose(back.skinning.dense_weights(), result.skinning.dense_weights(), atol=1e-6)
    _, baked = bake_points(path, result.animation.time_codes)
    np.testing.assert_allclose(baked, back.animation.frames, atol=1e-5 * diag)


def test_mesh_with_its_own_joint_order_is_remapped(tmp_path):
    result = random_decomposition("free", seed=4)
    path = write_usd(result, tmp_path / "rig.usda")
    stage = Usd.Stage.Open(str(path))
    mesh = stage.GetDefaultPrim().GetChild("mesh")
    binding = UsdSkel.BindingAPI(mesh)
    joints = list(result.skeleton.joint_paths())
    order = joints[::-1]  # the mesh lists the joints backwards
    binding.CreateJointsAttr(Vt.TokenArray(order))
    skel_to_mesh = {j: order.index(name) for j, name in enumerate(joints)}
    old = np.asarray(binding.GetJointIndicesAttr().Get(), dtype=np.int32)
    binding.GetJointIndicesAttr().Set(Vt.IntArray.FromNumpy(np.array([skel_to_mesh[i] for i in old], np.int32)))
    stage.Save()
    back = load_skinned(path)
    np.testing.assert_allclose(back.animation.frames, result.skinning.skin(), atol=1e-5 * result.animation.bbox_diagonal())


def test_plain_animation_is_not_a_skinned_asset(tmp_path):
    path = write_animation(make_animation(), tmp_path / "plain.usda")
    with pytest.raises(InputError, match="no mesh bound to a skeleton"):
        load_skinned(path)
    with pytest.raises(InputError, match="cannot open"):
        load_skinned(tmp_path / "missing.usda")


def test_a_rig_read_back_has_no_report_and_writes_again(tmp_path):
    result = random_decomposition("chain", seed=5)
    back = load_skinned(write_usd(result, tmp_path / "rig.usda"))
    assert back.report is None  # nothing was solved
    again = write_usd(back, tmp_path / "again.usdc")
    assert validation_errors(again) == []
    stage = Usd.Stage.Open(str(again))
    assert not [a for a in stage.GetDefaultPrim().GetAttributes() if a.GetName().startswith("warpskin:")]
    _, baked = bake_points(again, result.animation.time_codes)
    np.testing.assert_allclose(baked, result.skinning.skin(), atol=1e-5 * result.animation.bbox_diagonal())


def test_several_skinned_meshes_name_the_parameter(tmp_path):
    path = write_usd(random_decomposition("free"), tmp_path / "rig.usda")
    stage = Usd.Stage.Open(str(path))
    stage.DefinePrim("/synthetic/mesh2").GetReferences().AddInternalReference("/synthetic/mesh")
    stage.Save()
    with pytest.raises(InputError, match="2 skinned meshes; name one with `mesh`"):
        load_skinned(path)
    assert load_skinned(path, mesh="/synthetic/mesh2").animation.mesh_path == "/synthetic/mesh2"


def test_two_layer_is_authored_in_memory_and_exported_once(tmp_path, monkeypatch):
    # A hand-made two-layer rig (no solver): 3 master bones, 2 virtual bones.
    base = random_decomposition("chain", seed=6)
    n = base.skinning.vertex_count
    rng = np.random.default_rng(6)
    first = rng.random(n)
    factors = TwoLayer(
        rest=base.skinning.rest,
        dictionary=np.array([[0.7, 0.0], [0.3, 0.4], [0.0, 0.6]]),
        indices=np.tile(np.array([0, 1], np.int32), (n, 1)),
        coefficients=np.stack([first, 1.0 - first], axis=1),
        transforms=base.skinning.transforms,
    )
    result = Decomposition(base.animation, factors.skinning(), base.skeleton,
                           {"virtual_bones": 2, "card_two_layer": 3 + 2 * n, "e_rms": 0.5}, two_layer=factors)
    exports = []

    def count(stage, out):
        exports.append(out)
        return export_stage(stage, out)

    def no_reopen(*args, **kwargs):
        raise AssertionError("the writer reopened a stage")

    export_stage = twolayer_io.export_stage
    monkeypatch.setattr(twolayer_io, "export_stage", count)
    monkeypatch.setattr(Usd.Stage, "Open", no_reopen)
    path = write_two_layer(result, tmp_path / "two.usdc")
    monkeypatch.undo()
    assert exports == [path] and [p.name for p in tmp_path.iterdir()] == ["two.usdc"]
    assert validation_errors(path) == []
    stage = Usd.Stage.Open(str(path))
    root = stage.GetDefaultPrim()
    assert (root.GetAttribute("warpskin:virtual_bones").Get(), root.GetAttribute("warpskin:e_rms").Get()) == (2, 0.5)
    back = load_two_layer(path)
    np.testing.assert_allclose(back.dictionary, factors.dictionary, atol=1e-7)
    np.testing.assert_allclose(back.coefficients, factors.coefficients, atol=1e-7)
    diag = base.animation.bbox_diagonal()
    _, baked = bake_points(path, base.animation.time_codes)
    np.testing.assert_allclose(baked, factors.skin(), atol=1e-5 * diag)
