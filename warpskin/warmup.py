"""Compile every kernel ahead of time: :func:`warmup` on this machine, :func:`ship` for the package.

Warp compiles a module's kernels the first time they run on a device and
keeps the binaries in its kernel cache (``~/.cache/warp``, or
``WARP_CACHE_PATH``). A fresh machine or container pays those compiles in its
first solve. ``warpskin warmup`` pays them ahead, once, at install or image
build time: it runs every part of warpskin on a tiny synthetic rig, on each
device asked for, so that every module (and every per-size kernel the usual
options need) is built into the cache. A later process on a machine with the
same cache compiles nothing; anything new still compiles as usual.

:func:`ship` builds the binaries that travel inside the package
(``warpskin/kernels/shipped``, see :mod:`warpskin.kernels.binaries`), so
that a fresh machine with an empty cache loads them instead of compiling.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Sequence
from pathlib import Path

CUDA_ARCHS = (75, 80, 86, 89, 90, 100, 120)
"""The CUDA architectures whose cubins ship: Turing to Blackwell (T4, A100, A10/RTX 30, L4/L40/RTX 40, H100/H200,
B200, RTX 50). Cubins, not PTX: PTX would still be compiled by the driver on a fresh machine."""


def kernel_modules(max_influences: Sequence[int] = (4,)) -> list:
    """Every Warp module a usual run uses: the shared ones and the per-size kernels for these K values."""
    from .compression import kernels_reduce, kernels_twolayer
    from .kernels import common, playback, segments
    from .kernels.binaries import module_of
    from .ssdr import (kernels_bonemodels, kernels_clustering, kernels_correctives, kernels_lanes,
                       kernels_moments, kernels_rebalance, kernels_smoothness, kernels_subspace, kernels_transforms,
                       kernels_weights)  # fmt: skip
    from .ssdr.solver import own_module_kernels

    # Both orders of the weight solve's frame pass: CUDA runs by bone, the CPU in slot order.
    weights = [kernels_weights.weight_kernel(k, by_bone=b) for k in max_influences for b in (False, True)]
    items = [*weights, *own_module_kernels(), segments._count_segments, segments, kernels_transforms,
             kernels_subspace, kernels_lanes, kernels_bonemodels, common, kernels_moments, kernels_twolayer,
             kernels_clustering, kernels_correctives, kernels_smoothness, kernels_rebalance, playback,
             *kernels_twolayer.sized_kernels(), *kernels_reduce.sized_kernels()]  # fmt: skip
    modules = []
    for item in items:
        module = module_of(item)
        if module not in modules:
            modules.append(module)
    return modules


def warmup(devices: Sequence[str] = ("cpu",), *, max_influences: Sequence[int] = (4,)) -> dict:
    """Build the kernels of every solver into Warp's kernel cache.

    Args:
        devices: Warp devices to build for (``"cpu"``, ``"cuda:0"``, ...).
        max_influences: the K values to build the weight solve for (its
            kernels are made per size).

    Returns:
        ``{device: seconds}`` spent on each device.
    """
    import warp as wp

    from . import synthetic
    from .compression import compress, reduce_weights
    from .device import init_warp
    from .kernels.launch import cpu_threads, preload
    from .skeleton import extract_skeleton
    from .ssdr import decompose

    anim, truth, _ = synthetic.tube(frames=8, seed=0)
    seconds = {}
    for device in devices:
        dev = init_warp(device)
        start = time.perf_counter()
        # Every module at once (shipped, or compiled side by side on the CPU); the runs below
        # build whatever per-size kernel is left. On CUDA a solve loads modules at their first
        # launch, so those the tiny runs never launch (the split/merge event's) are loaded here.
        modules = kernel_modules(max_influences)
        if dev.is_cuda:
            # Side by side on every core: with Warp's default of 4 at a time, an empty cache
            # with nothing shipped took 109 s here on the H100's 16-core host.
            wp.force_load(device=dev, modules=modules, max_workers=cpu_threads())
        else:
            preload(modules, dev)
        for k in max_influences:
            # Sizes that take both the one-thread-per-bone and the chunked paths of the moments.
            decompose(anim, 4, max_influences=k, iterations=2, device=device)
            decompose(anim, 4, max_influences=k, iterations=2, device=device, fast_init=True)
            extract_skeleton(anim, 6, max_influences=k, iterations=3, device=device)
        reduce_weights(truth, 1, device=device)  # the reduction's solve and subset search
        faces = (anim.face_counts, anim.face_indices)
        compress(truth, 2, faces=faces, iterations=2, device=device)
        seconds[str(dev)] = time.perf_counter() - start
    return seconds


def ship(archive=None, *, cuda_archs: Sequence[int] = CUDA_ARCHS, max_influences: Sequence[int] = (4, 8),
         progress=None) -> Path:  # fmt: skip
    """Build the shipped kernels: every module for the portable CPU target and as cubins for ``cuda_archs``.

    Needs no GPU (Warp compiles CUDA with NVRTC). The result replaces
    ``archive`` (default: the package's ``kernels/shipped/<warp version>.zip``);
    other Warp versions' archives there are removed. A module whose binaries
    the archive already holds (its folders carry its content hash, so it is
    unchanged) is copied over rather than compiled again; the others' CUDA
    compiles run side by side. Only the metadata and the binaries are kept
    (no generated sources). ``progress(name)`` is called before each module
    that compiles.

    Returns:
        The archive written.

    Raises:
        RuntimeError: this CPU has no portable target (not x86-64-v3), so its
            objects would not load on other machines.
    """
    import shutil
    import tempfile
    import zipfile
    from concurrent.futures import ThreadPoolExecutor

    import warp as wp

    from .device import init_warp
    from .kernels.binaries import OPTIONS, SHIPPED, pack
    from .kernels.launch import cpu_threads

    init_warp("cpu")
    if "cpu_compiler_flags" not in OPTIONS:
        raise RuntimeError("this CPU has no portable target (x86-64-v3): its kernel objects would not ship")
    target = Path(archive) if archive is not None else SHIPPED / f"{wp.config.version}.zip"
    target.parent.mkdir(parents=True, exist_ok=True)
    cache = Path(wp.config.kernel_cache_dir)
    with tempfile.TemporaryDirectory(prefix="warpskin-ship-") as work:
        work = Path(work)
        todo = []
        with zipfile.ZipFile(target) if target.is_file() else contextlib.nullcontext() as old:
            have = set(old.namelist()) if old is not None else set()
            for module in kernel_modules(max_influences):
                # CPU launches use block_dim 1 (its own hash and folder), CUDA launches the module's.
                cpu, gpu = module.get_module_identifier(block_dim=1), module.get_module_identifier()
                members = [n for n in have if n.startswith((f"{cpu}/", f"{gpu}/"))]
                cubins = {f"{gpu}/{gpu}.sm{arch}.cubin" for arch in cuda_archs}
                if any(n.startswith(f"{cpu}/") and n.endswith(".o") for n in members) and cubins <= have:
                    for name in members:
                        if not name.endswith(".cubin") or name in cubins:
                            old.extract(name, work)
                else:
                    todo.append(module)
        for module in todo:
            if progress is not None:
                progress(module.name)
            wp.force_load(device="cpu", modules=[module])
            name = module.get_module_identifier(block_dim=1)
            (work / name).mkdir(exist_ok=True)
            for built in [*(cache / name).glob("*.meta"), *(cache / name).glob("*.o")]:
                shutil.copyfile(built, work / name / built.name)

        def cuda(module):
            out = work / module.get_module_identifier()
            wp.compile_aot_module(module, arch=list(cuda_archs), module_dir=out, use_ptx=False)
            for source in out.glob("*.cu"):
                source.unlink()

        if cuda_archs and todo:  # NVRTC runs outside the GIL: modules side by side
            with ThreadPoolExecutor(max_workers=min(len(todo), cpu_threads())) as pool:
                list(pool.map(cuda, todo))
        pack(work, target)
    if archive is None:  # the package's: one Warp version at a time
        for old in SHIPPED.glob("*.zip"):
            if old != target:
                old.unlink()
    return target
