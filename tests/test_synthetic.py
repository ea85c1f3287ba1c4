"""warpskin.synthetic: the generators reproduce their own ground-truth rigs."""

from __future__ import annotations

import time

import numpy as np
import pytest

from warpskin import synthetic
from warpskin.animation import MeshAnimation, triangulate
from warpskin.model import Skeleton, Skinning

# Frames are float32 copies of a float64 LBS: relative rounding ~1e-7.
SKIN_RTOL = 1e-5

GENERATORS = {
    "tube": lambda seed=0: synthetic.tube(seed=seed),
    "tube_k3": lambda seed=0: synthetic.tube(segments=5, frames=12, max_influences=3, seed=seed),
    "tube_rigid": lambda seed=0: synthetic.tube(frames=6, max_influences=1, seed=seed),
    "creature": lambda seed=0: synthetic.creature(seed=seed),
    "creature_k2": lambda seed=0: synthetic.creature(frames=10, max_influences=2, seed=seed),
    "articulated": lambda seed=0: synthetic.articulated(3001, 30, 12, seed=seed),
    "articulated_k2": lambda seed=0: synthetic.articulated(2000, 8, 25, seed=seed, max_influences=2),
}


@pytest.fixture(scope="module", params=sorted(GENERATORS))
def generated(request):
    return request.param, GENERATORS[request.param]()


def test_types_and_shapes(generated):
    _, (anim, skin, skel) = generated
    assert isinstance(anim, MeshAnimation) and isinstance(skin, Skinning) and isinstance(skel, Skeleton)
    anim.validate()
    n, t, b = anim.vertex_count, anim.frame_count, skin.bone_count
    assert anim.frames.shape == (t, n, 3) and anim.frames.dtype == np.float32
    assert skin.rest.shape == (n, 3) and np.array_equal(skin.rest, anim.rest)
    assert skin.indices.dtype == np.int32 and skin.indices.shape == skin.weights.shape
    assert skin.transforms.shape == (t, b, 4, 4)
    assert skel.joint_count == b and skel.parents.shape == (b,) and skel.bind_transforms.shape == (b, 4, 4)
    assert len(set(skel.joint_names)) == b
    assert np.array_equal(anim.time_codes, np.arange(t))
    assert anim.time_codes_per_second == 24.0 and anim.up_axis == "Y" and anim.meters_per_unit in (0.01, 1.0)
    assert np.isfinite(skin.transforms).all()


def test_frames_are_the_skinned_rig(generated):
    _, (anim, skin, _) = generated
    reference = skin.skin()
    assert np.abs(anim.frames - reference).max() <= SKIN_RTOL * anim.bbox_diagonal()


def test_weights_are_affine_non_negative_k_sparse(generated):
    _, (_, skin, _) = generated
    w, idx = skin.weights, skin.indices
    assert (w >= 0).all()
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)
    assert idx.min() >= 0 and idx.max() < skin.bone_count
    assert ((w > 0).sum(axis=1) <= skin.max_influences).all()
    assert (np.diff(w, axis=1) <= 0).all(), "slots sorted by decreasing weight"
    dense = skin.dense_weights()
    assert ((dense > 0).sum(axis=1) <= skin.max_influences).all()  # no bone twice in one row
    assert (dense.sum(axis=0) > 0).all(), "every bone moves some vertex"


def test_transforms_are_rigid_and_rest_is_undeformed(generated):
    _, (anim, skin, _) = generated
    r = skin.transforms[..., :3, :3]
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-9)
    np.testing.assert_array_equal(skin.transforms[..., 3, :], np.broadcast_to([0, 0, 0, 1.0], r.shape[:-2] + (4,)))
    # The rest pose is not a frame: frame 0 (and every frame) is posed.
    moved = np.linalg.norm(anim.frames - anim.rest[None], axis=2).max(axis=1)
    assert moved[0] > 1e-2 * anim.bbox_diagonal()
    assert (moved > 1e-3 * anim.bbox_diagonal()).all()


def test_skeleton_parents_before_children(generated):
    _, (_, skin, skel) = generated
    parents = skel.parents
    assert parents.dtype == np.int32
    assert parents[0] == -1
    for j, p in enumerate(parents):
        assert p < j
    np.testing.assert_allclose(skel.bind_transforms[:, 3], np.broadcast_to([0, 0, 0, 1.0], (skel.joint_count, 4)))
    assert len(skel.joint_paths()) == skel.joint_count


def test_joints_stay_attached(generated):
    """A child's joint moves with its parent bone: the rig is a real skeleton, not free bones."""
    _, (_, skin, skel) = generated
    world = skin.transforms @ skel.bind_transforms[None]  # [T, B, 4, 4]
    for j, p in enumerate(skel.parents):
        if p < 0:
            continue
        joint = np.append(skel.bind_transforms[j, :3, 3], 1.0)
        via_parent = skin.transforms[:, p] @ joint
        np.testing.assert_allclose(world[:, j, :3, 3], via_parent[:, :3], atol=1e-9)


@pytest.mark.parametrize("name", sorted(GENERATORS))
def test_deterministic_and_seeded(name):
    a, sa, ka = GENERATORS[name](seed=3)
    b, sb, kb = GENERATORS[name](seed=3)
    np.testing.assert_array_equal(a.frames, b.frames)
    np.testing.assert_array_equal(a.rest, b.rest)
    np.testing.assert_array_equal(a.face_indices, b.face_indices)
    np.testing.assert_array_equal(sa.weights, sb.weights)
    np.testing.assert_array_equal(sa.indices, sb.indices)
    np.testing.assert_array_equal(ka.parents, kb.parents)
    c, _, _ = GENERATORS[name](seed=4)
    assert c.frames.shape != a.frames.shape or np.abs(c.frames - a.frames).max() > 1e-3 * a.bbox_diagonal()


def test_tube_defaults():
    anim, skin, skel = synthetic.tube()
    assert anim.name == "tube" and anim.meters_per_unit == 0.01
    assert anim.vertex_count == (4 * 6 + 1) * 12 and anim.frame_count == 40
    assert skin.bone_count == 4 and skin.max_influences == 2
    assert (anim.face_counts == 4).all()
    assert skel.parents.tolist() == [-1, 0, 1, 2]
    # Blending across joints: some vertices have two bones, the middle of a segment one.
    used = (skin.weights > 0).sum(axis=1)
    assert (used == 2).any() and (used == 1).any()
    # Joints sit on the tube's axis, in the rest pose and posed.
    rings = anim.rest.reshape(-1, 12, 3)
    posed = anim.frames.reshape(anim.frame_count, -1, 12, 3).mean(axis=2)
    world = skin.transforms @ skel.bind_transforms[None]
    for j in range(4):
        ring = 6 * j
        np.testing.assert_allclose(rings[ring].mean(axis=0), skel.bind_transforms[j, :3, 3], atol=1e-9)
        np.testing.assert_allclose(posed[:, ring], world[:, j, :3, 3], atol=1e-4)


def test_tube_rigid_k1():
    _, skin, _ = synthetic.tube(frames=6, max_influences=1)
    assert skin.max_influences == 1 and np.all(skin.weights == 1.0)


def test_creature():
    anim, skin, skel = synthetic.creature()
    assert anim.name == "creature"
    assert 1500 <= anim.vertex_count <= 3000 and anim.frame_count == 40
    assert 10 <= skin.bone_count <= 14 and skin.max_influences == 4
    assert (anim.face_counts == 3).all()
    names = skel.joint_names
    for part in ("spine", "chest", "neck", "head", "tail_0"):
        assert part in names
    assert sum(name.startswith("leg_") for name in names) == 8
    # Smooth near joints, rigid elsewhere.
    used = (skin.weights > 0).sum(axis=1)
    assert (used >= 2).mean() > 0.1 and (used == 1).mean() > 0.4
    # Closed, outward-facing capsules: positive volume.
    tri = triangulate(anim.face_counts, anim.face_indices)
    a, b, c = (anim.rest[tri[:, i]] for i in range(3))
    assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() > 0
    # Cyclic: the motion loops, the last frame leads back to the first.
    step = np.abs(anim.frames[1:] - anim.frames[:-1]).max()
    assert np.abs(anim.frames[0] - anim.frames[-1]).max() < 2 * step


def test_articulated_benchmark_shapes_and_speed():
    start = time.perf_counter()
    anim, skin, skel = synthetic.articulated(20000, 50, 30)
    seconds = time.perf_counter() - start
    assert seconds < 2.0, f"articulated(20000, 50, 30) took {seconds:.2f} s"
    assert anim.name == "articulated"
    assert anim.frames.shape == (50, 20000, 3) and anim.frames.dtype == np.float32
    assert skin.transforms.shape == (50, 30, 4, 4)
    assert skin.indices.shape == (20000, 4) and skel.joint_count == 30
    assert anim.face_count > 0 and anim.face_indices.max() == 19999
    # Every vertex is on some face.
    assert np.unique(anim.face_indices).size == anim.vertex_count


@pytest.mark.parametrize("vertex_count", [180, 181, 182, 1000, 4099])
def test_articulated_exact_vertex_counts(vertex_count):
    anim, skin, _ = synthetic.articulated(vertex_count, 3, 30, seed=1)
    assert anim.vertex_count == vertex_count
    assert np.unique(anim.face_indices).size == vertex_count
    assert np.abs(anim.frames - skin.skin()).max() <= SKIN_RTOL * anim.bbox_diagonal()


def test_skinning_blocks_do_not_change_the_result(monkeypatch):
    """Cutting the work into small blocks (as for N = 1e6, T = 1000) gives the same frames."""
    anim, skin, _ = synthetic.articulated(1500, 7, 9, seed=2)
    monkeypatch.setattr(synthetic.kinematics, "BLOCK", 1)  # the smallest blocks: 16 vertices
    again, _, _ = synthetic.articulated(1500, 7, 9, seed=2)
    np.testing.assert_allclose(again.frames, anim.frames, atol=SKIN_RTOL * anim.bbox_diagonal())


def test_skinning_helper_merges_repeated_bones():
    rng = np.random.default_rng(0)
    rest = rng.normal(size=(50, 3))
    transforms = np.tile(np.eye(4), (4, 3, 1, 1))
    transforms[:, :, :3, 3] = rng.normal(size=(4, 3, 3))
    indices = rng.integers(0, 3, size=(50, 3)).astype(np.int32)
    indices[:, 1] = indices[:, 0]  # the same bone in two slots
    weights = rng.uniform(0.1, 1.0, size=(50, 3))
    weights /= weights.sum(axis=1, keepdims=True)
    expected = Skinning(rest, indices, weights, transforms).skin()
    got = synthetic.kinematics.skin_float32(rest, indices, weights, transforms)
    np.testing.assert_allclose(got, expected, atol=1e-5)


@pytest.mark.parametrize(
    "call",
    [
        lambda: synthetic.tube(frames=1),
        lambda: synthetic.tube(segments=0),
        lambda: synthetic.tube(sides=2),
        lambda: synthetic.creature(max_influences=0),
        lambda: synthetic.articulated(100, 10, 30),
        lambda: synthetic.articulated(1000, 1, 3),
        lambda: synthetic.articulated(1000, 10, 0),
    ],
)
def test_bad_arguments(call):
    with pytest.raises(ValueError):
        call()
