"""Bones beyond rigid: scaled bones (UsdSkel-exact) and affine (flex) bones.

``warpskin.decompose(anim, bones, bone_model="scaled" | "affine")``: SSDR's
clustering, then the alternation with :class:`BoneModelFitter` as its
transform step (:mod:`.kernels_bonemodels`, from the same per-bone moments):

* ``"scaled"``: per frame a rotation, a translation and a per-axis scale in a
  fixed frame per bone - its bind rotation, the principal axes of its
  vertices after the clustering. UsdSkel's skinning transform is
  ``world(t) * inverse(bind)`` and a joint's local transform is
  scale-rotate-translate, so with ``bind = [B | c]`` these are exactly
  SkelAnimation ``translations``/``rotations``/``scales``; the scales are
  rounded to float16 in the solver (UsdSkel stores half-precision scales)
  and the rotation and translation refitted to them, so the file reproduces
  the fit. 9 numbers a bone and frame instead of rigid bones' 6 (7 stored).
* ``"affine"``: a general 3x4 per bone and frame (the talk's flex bones,
  12 numbers). UsdSkel cannot hold them: :func:`warpskin.write_usd`
  refuses; they are for comparison in the Python API.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from . import kernels_bonemodels as kb
from .steps import TransformFitter

#: Bone models and their kernel modes.
BONE_MODELS = {"scaled": kb.SCALED, "affine": kb.AFFINE}


class BoneModelFitter(TransformFitter):
    """:class:`~warpskin.ssdr.steps.TransformFitter` whose update fits scaled or affine bones.

    The scaled bones' frames (:attr:`axes`, [B, 3, 3], rotations) are the
    principal axes of each bone's weighted rest vertices at the first update,
    then fixed: they are the bones' bind rotations.
    """

    def __init__(self, data, bone_count: int, model: str):
        super().__init__(data, bone_count)
        self.mode = BONE_MODELS[model]
        self.axes: np.ndarray | None = None
        self._axes_device: wp.array | None = None

    def update(self, transforms: wp.array, sweeps: int, joints=None, locked=None) -> None:
        if joints is not None or locked is not None:
            raise ValueError("scaled and affine bones have no joint constraints or locks")
        if self.axes is None:
            self.axes = principal_axes(self._pair.numpy())
            self._axes_device = wp.array(self.axes, dtype=wp.mat33d, device=transforms.device)
        kb.update_bones(self._frame, self._pair, self._counts, self._neighbours, self._axes_device, transforms,
                        mode=self.mode, sweeps=sweeps)  # fmt: skip


def principal_axes(pair_mom: np.ndarray) -> np.ndarray:
    """Per bone, the eigenvectors of its weighted rest covariance (largest first, det +1), [B, 3, 3].

    From the self moments ``P[j, j] = sum_i w_ij^2 [v_i; 1][v_i; 1]^T`` ([B, B, 4, 4]);
    a bone without mass gets the identity.
    """
    own = pair_mom[np.arange(pair_mom.shape[0]), np.arange(pair_mom.shape[0])]  # [B, 4, 4]
    mass = own[:, 3, 3]
    safe = np.where(mass > 0, mass, 1.0)
    mean = own[:, :3, 3] / safe[:, None]
    cov = own[:, :3, :3] - safe[:, None, None] * mean[:, :, None] * mean[:, None, :]
    _, vectors = np.linalg.eigh(cov)
    axes = vectors[:, :, ::-1].copy()
    axes[np.linalg.det(axes) < 0, :, 2] *= -1.0
    axes[mass <= 0] = np.eye(3)
    return axes


