"""Reading UsdSkel assets back: load_skinned and bake_points against the model written."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdSkel, Vt

from warpskin.errors import InputError
from warpskin.io import write_animation, write_usd
from warpskin.io.skinned import bake_points, load_skinned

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
