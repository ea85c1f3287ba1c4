"""Where the kernels' machine code comes from: build options, shipped binaries, the fallback compile.

Warp compiles a module the first time one of its kernels runs on a device and
keeps the result in its kernel cache. A fresh machine (a farm node, a new
container) pays those compiles in its first solve: about 15 s on a 2-core CPU.
Three things here cut that cost:

- :data:`OPTIONS`, set on every warpskin module: no adjoint (backward) code,
  which warpskin never runs and which more than doubled the weight solve's
  compile time on the CPU (tripled it with NVRTC); cubins on CUDA, which a driver loads
  as they are (PTX it would compile again on each fresh machine);
  and on x86-64 CPUs with AVX2 and FMA a generic ``x86-64-v3`` target instead
  of Warp's ``-march=native``, so that a CPU object built on one machine loads
  on another (the solve ran as fast either way).
- The shipped binaries: objects for that CPU target and cubins for the usual
  CUDA architectures, built ahead by ``warpskin warmup --ship`` into
  ``warpskin/kernels/shipped/<warp version>.zip`` in the layout of Warp's own
  cache. :func:`seed_cache` copies what the cache lacks into it when Warp
  starts, so a fresh machine loads them instead of compiling.
- Anything else (another Warp version, another CPU, a module edited since the
  binaries were built: the folder names carry the module's content hash)
  compiles as usual.
"""

from __future__ import annotations

import os
import platform
import shutil
import zipfile
from pathlib import Path

import warp as wp

SHIPPED = Path(__file__).parent / "shipped"
# Instruction sets of x86-64-v3 as /proc/cpuinfo names them (lzcnt is "abm" there).
_V3_FLAGS = {"avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave"}


def _portable_cpu_flags() -> str | None:
    """Warp's CPU flags with its ``-march=native`` replaced by ``x86-64-v3``, where this CPU has that set."""
    flags = getattr(wp.config, "cpu_compiler_flags", None)
    if not flags or "-march=native" not in flags.split() or platform.machine().lower() not in ("x86_64", "amd64"):
        return None
    try:
        with open("/proc/cpuinfo") as f:
            have = next((set(line.split(":", 1)[1].split()) for line in f if line.startswith("flags")), set())
    except OSError:  # not Linux: keep Warp's native target
        return None
    if not _V3_FLAGS <= have:
        return None
    # Warp's compiler takes cc1 options: -target-cpu, not the driver's -march.
    return " ".join("-target-cpu x86-64-v3" if f == "-march=native" else f for f in flags.split())


# cubins rather than PTX on CUDA: the shipped kind, and no driver JIT on a fresh machine.
OPTIONS: dict = {"enable_backward": False, "cuda_output": "cubin"}
if (_flags := _portable_cpu_flags()) is not None:
    OPTIONS["cpu_compiler_flags"] = _flags


def fused(options: dict) -> dict:
    """``options`` with the CPU compiler fusing multiplies into adds across statements (FMA).

    Warp's code is one statement an operation, so its CPU objects fuse none by default (NVRTC
    fuses on CUDA). Only for modules whose sums are plain multiply-add streams and measured
    faster that way: the last bits of their results change (deterministically, one target).
    """
    flags = options.get("cpu_compiler_flags") or getattr(wp.config, "cpu_compiler_flags", None)
    if not flags:
        return dict(options)
    return {**options, "cpu_compiler_flags": f"{flags} -ffp-contract=fast"}


def shipped_archive() -> Path:
    """The shipped binaries for this Warp version: ``<version>.zip`` in the package, or in ``WARPSKIN_KERNELS``."""
    root = os.environ.get("WARPSKIN_KERNELS")
    return (Path(root) if root else SHIPPED) / f"{wp.config.version}.zip"


def pack(folder: Path, archive: Path) -> None:
    """Zip a folder laid out like Warp's cache (``<module folder>/<file>``) into ``archive``, LZMA per file.

    Cubins shrink about 7 times; a zip lists its members without reading them,
    so seeding a warm cache costs a listing and a ``stat`` per file.
    """
    part = archive.with_name(archive.name + ".part")
    with zipfile.ZipFile(part, "w", compression=zipfile.ZIP_LZMA) as z:
        for path in sorted(folder.glob("*/*")):
            z.write(path, f"{path.parent.name}/{path.name}")
    os.replace(part, archive)


def module_of(item) -> wp.Module:
    """The Warp module of a Python module holding Warp code, of a kernel (a per-size one has its own), or itself."""
    if isinstance(item, wp.Module):
        return item
    return item.module if isinstance(item, wp.Kernel) else wp.get_module(item.__name__)


_seeded = False


def seed_cache() -> int:
    """Copy the shipped binaries that Warp's kernel cache lacks into it; return how many files were copied.

    Copied: the CPU objects and metadata, and the cubins of the architectures
    of this machine's CUDA devices.

    Warp then finds them as if it had compiled them (the layout is its own
    cache's: a folder per module and content hash, a file per CPU target or
    CUDA architecture), and whatever is not there compiles as usual. Once per
    process; files land under a temporary name first, so a process reading the
    cache at the same time never sees half a file. A cache that cannot be
    written is left alone.
    """
    global _seeded
    if _seeded:
        return 0
    _seeded = True
    archive = shipped_archive()
    if not archive.is_file():
        return 0
    cache = Path(wp.config.kernel_cache_dir)
    # Cubins only for this machine's cards: most of the archive, and not worth unpacking elsewhere.
    cubins = tuple(f".sm{d.arch}.cubin" for d in wp.get_cuda_devices())
    copied = 0
    try:
        with zipfile.ZipFile(archive) as z:
            for name in z.namelist():
                dest = cache / name
                if name.endswith("/") or (name.endswith(".cubin") and not name.endswith(cubins)) or dest.exists():
                    continue
                dest.parent.mkdir(parents=True, exist_ok=True)
                part = dest.with_name(f".{dest.name}.{os.getpid()}.part")
                with z.open(name) as src, open(part, "wb") as out:
                    shutil.copyfileobj(src, out)
                os.replace(part, dest)
                copied += 1
    except (OSError, zipfile.BadZipFile):  # a read-only cache or a damaged archive: compile as usual
        pass
    return copied
