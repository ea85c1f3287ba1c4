"""Several takes, one rig (``decompose A B -o OUT``), and bones of fixed length (``--fixed-lengths``)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from pxr import Usd, UsdSkel

import warpskin
from warpskin import cli, synthetic
from warpskin.animation import join_clips
from warpskin.errors import InputError
from warpskin.io import bake_points, validation_errors, write_animation
from warpskin.io.clips import VARIANT_SET, clip_names
from warpskin.metrics import reconstruction_error

FAST = ["--bones", "4", "--iterations", "6", "--quiet"]


def takes(anim, cut: int):
    """``anim`` cut in two takes at frame ``cut``, each on its own timeline from 0."""
    first = replace(anim, frames=anim.frames[:cut], time_codes=np.arange(cut, dtype=float), name="walk")
    second = replace(anim, frames=anim.frames[cut:], time_codes=np.arange(anim.frame_count - cut, dtype=float),
                     name="run")  # fmt: skip
    return first, second


@pytest.fixture(scope="module")
def tube():
    return synthetic.tube(seed=0)


def test_join_keeps_each_take_and_its_time_codes(tube):
    anim, _, _ = tube
    walk, run = takes(anim, 10)
    joined = join_clips([walk, run], ["walk", "walk"])
    assert [(c.name, c.start, c.stop) for c in joined.clips] == [("walk", 0, 10), ("walk_1", 10, anim.frame_count)]
    np.testing.assert_array_equal(joined.frames, anim.frames)
    np.testing.assert_array_equal(joined.time_codes[10:], np.arange(anim.frame_count - 10))
    assert join_clips([walk], ["2 left-foot"]).clips[0].name == "_2_left_foot"


@pytest.mark.parametrize("change, message", [
    (lambda a: replace(a, rest=a.rest[:-1], frames=a.frames[:, :-1]), "vertices"),
    (lambda a: replace(a, face_indices=a.face_indices[::-1].copy()), "faces"),
    (lambda a: replace(a, rest=a.rest + 0.01 * a.bbox_diagonal()), "rest pose"),
])  # fmt: skip
def test_takes_of_different_characters_are_refused(tube, change, message):
    anim, _, _ = tube
    walk, run = takes(anim, 10)
    with pytest.raises(InputError, match=message):
        join_clips([walk, change(run)])


def test_each_take_plays_its_own_motion_in_usdskel(tube, tmp_path):
    anim, _, _ = tube
    walk, run = takes(anim, 10)
    result = warpskin.decompose([walk, run], 4, iterations=10)
    assert [c.name for c in result.animation.clips] == ["walk", "run"]
    assert result.skinning.frame_count == anim.frame_count  # one weight set, every frame's motion
    path = warpskin.write_usd(result, tmp_path / "takes.usda")
    assert validation_errors(path) == []
    stage = Usd.Stage.Open(str(path))
    assert clip_names(stage) == ["walk", "run"]
    root = next(p for p in stage.Traverse() if p.IsA(UsdSkel.Root))
    assert root.GetVariantSet(VARIANT_SET).GetVariantSelection() == "walk"  # the first take by default
    reconstruction = result.skinning.skin()
    for clip, take in zip(result.animation.clips, (walk, run)):
        codes, points = bake_points(path, clip=clip.name)
        np.testing.assert_array_equal(codes, take.time_codes)
        np.testing.assert_allclose(points, reconstruction[clip.start:clip.stop], atol=1e-4 * anim.bbox_diagonal())
        # And against the take itself: as good as the joined fit says.
        own = reconstruction_error(take.frames, points, anim.bbox_diagonal()).e_rms
        assert own < 3.0 * result.report.e_rms + 0.05
    with pytest.raises(InputError, match="no clip named"):
        bake_points(path, clip="jump")


def test_the_command_takes_several_files_and_names_clips_after_them(tube, tmp_path, capfd):
    anim, _, _ = tube
    walk, run = takes(anim, 12)
    a = write_animation(walk, tmp_path / "walk cycle.usda")
    b = write_animation(run, tmp_path / "run.usda")
    out, report = tmp_path / "rig.usdc", tmp_path / "rig.json"
    assert cli.main(["decompose", str(a), str(b), "-o", str(out), "--report", str(report), *FAST]) == 0
    data = json.loads(report.read_text())
    assert data["clips"] == ["walk_cycle", "run"] and data["input"] == [str(a), str(b)]
    assert clip_names(Usd.Stage.Open(str(out))) == ["walk_cycle", "run"]
    other = replace(run, rest=run.rest * 1.5, frames=run.frames * 1.5)
    c = write_animation(other, tmp_path / "giant.usda")
    assert cli.main(["decompose", str(a), str(c), "-o", str(tmp_path / "bad.usda"), *FAST]) == 2
    assert "the takes differ" in capfd.readouterr().err and not (tmp_path / "bad.usda").exists()


def test_fixed_lengths_hold_every_joint_below_the_root(tmp_path):
    anim, _, _ = synthetic.creature(seed=0)
    free = warpskin.extract_skeleton(anim)
    fixed = warpskin.extract_skeleton(anim, fixed_lengths=True)
    assert fixed.report.fixed_lengths and fixed.report.bone_length_change < 1e-9
    assert fixed.report.e_rms < 2.0 * free.report.e_rms  # a rigid skeleton still fits
    path = warpskin.write_usd(fixed, tmp_path / "fixed.usda")
    stage = Usd.Stage.Open(str(path))
    skel = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    query = UsdSkel.Cache().GetSkelQuery(skel)
    anim_query = query.GetAnimQuery()
    parents = np.asarray(query.GetTopology().GetParentIndices())
    times = anim_query.GetJointTransformTimeSamples()
    local = np.stack([np.asarray(anim_query.ComputeJointLocalTransforms(t), dtype=float) for t in times])
    translation = local[:, :, 3, :3]  # row-vector matrices: the translation is the last row
    child = parents >= 0
    extent = np.ptp(fixed.skeleton.bind_transforms[:, :3, 3], axis=0).max()
    drift = np.abs(translation[:, child] - translation[:1, child]).max()
    assert drift < 5e-5 * extent  # float32 in the file, nothing more
    root_motion = np.abs(translation[:, ~child] - translation[:1, ~child]).max()
    assert root_motion > 1e-3 * extent  # the root still moves
    codes, points = bake_points(path)
    np.testing.assert_allclose(points, fixed.skinning.skin(), atol=1e-4 * anim.bbox_diagonal())


def test_fixed_lengths_need_a_skeleton(tube, tmp_path, capfd):
    anim, _, _ = tube
    src = write_animation(anim, tmp_path / "tube.usda")
    assert cli.main(["decompose", str(src), "-o", str(tmp_path / "o.usda"), "--fixed-lengths", *FAST]) == 2
    assert "--fixed-lengths needs --skeleton" in capfd.readouterr().err


def test_a_batch_manifest_groups_takes(tube, tmp_path):
    pytest.importorskip("distributed")
    anim, _, _ = tube
    walk, run = takes(anim, 10)
    folder = tmp_path / "in"
    folder.mkdir()
    write_animation(walk, folder / "walk.usda")
    write_animation(run, folder / "run.usda")
    manifest = folder / "takes.json"
    manifest.write_text(json.dumps([{"input": ["walk.usda", "run.usda"], "name": "hero", "bones": 4,
                                     "iterations": 4}]))  # fmt: skip
    result = warpskin.batch(manifest, tmp_path / "out", local=1)
    assert result.ok, result.rows
    assert result.rows[0]["input"] == f"{folder / 'walk.usda'};{folder / 'run.usda'}"
    assert clip_names(Usd.Stage.Open(str(tmp_path / "out" / "hero.usda"))) == ["walk", "run"]


def test_takes_on_an_existing_rig(tmp_path):
    # New takes for a skinned character: its weights kept, each take's motion solved (--weights-from),
    # or its skeleton and animation kept, the weights solved over both takes (--skeleton-from).
    from warpskin.model import Decomposition

    anim, truth, skeleton = synthetic.creature(seed=0)
    rig = warpskin.write_usd(Decomposition(anim, truth, skeleton), tmp_path / "rig.usda")
    walk, run = takes(anim, 20)
    run = replace(run, time_codes=run.time_codes + 20)  # the rig's animation covers 0..39
    a, b = write_animation(walk, tmp_path / "walk.usda"), write_animation(run, tmp_path / "run.usda")
    for flag in ("--weights-from", "--skeleton-from"):
        out = tmp_path / f"{flag[2:]}.usda"
        assert cli.main(["decompose", str(a), str(b), "-o", str(out), flag, str(rig), "--quiet"]) == 0
        assert validation_errors(out) == []
        assert clip_names(Usd.Stage.Open(str(out))) == ["walk", "run"]
        for name, take in (("walk", walk), ("run", run)):
            codes, points = bake_points(out, clip=name)
            np.testing.assert_array_equal(codes, take.time_codes)
            assert reconstruction_error(take.frames, points, anim.bbox_diagonal()).e_rms < 0.05, (flag, name)
