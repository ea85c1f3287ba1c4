"""The device set-up the command line runs beside its loaders (warpskin.device.context_beside)."""

import threading

import pytest

from warpskin.device import context_beside, init_warp


def _device_threads():
    return [t for t in threading.enumerate() if t.name == "warpskin-device"]


def test_the_modules_are_loaded_when_the_block_ends():
    from warpskin.kernels import launch
    from warpskin.kernels.binaries import module_of
    from warpskin.ssdr import kernels_smoothness

    device = init_warp("cpu")
    key = (module_of(kernels_smoothness).name, device.alias)
    launch._loaded.discard(key)
    with context_beside(device, modules=lambda: [kernels_smoothness]):
        pass
    assert key in launch._loaded
    assert not _device_threads()


def test_a_failing_module_list_raises_and_leaves_no_thread():
    device = init_warp("cpu")

    def broken():
        raise ValueError("no such kernel")

    with pytest.raises(ValueError, match="no such kernel"):
        with context_beside(device, modules=broken):
            pytest.fail("the block must not run")
    assert not _device_threads()


def test_nothing_to_do_on_the_cpu_without_modules():
    with context_beside(init_warp("cpu")):
        assert not _device_threads()
