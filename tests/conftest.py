"""Shared fixtures: Warp started once, kernel tests run once per available device.

``device`` is parametrised over ``"cpu"`` and, when Warp sees a CUDA GPU,
``"cuda:0"``; without a GPU the CUDA case is simply not generated.
"""

from __future__ import annotations

import pytest
import warp as wp

from warpskin.device import init_warp

init_warp("cpu")

DEVICES = ["cpu"] + (["cuda:0"] if wp.is_cuda_available() else [])


@pytest.fixture(params=DEVICES)
def device(request):
    """A Warp device: every test that takes it runs once per available device."""
    return wp.get_device(request.param)
