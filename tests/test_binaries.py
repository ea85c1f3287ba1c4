"""The kernels' build options and the binaries that ship in the package (warpskin/kernels/shipped)."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import warp as wp

from warpskin.kernels import binaries
from warpskin.warmup import CUDA_ARCHS, kernel_modules

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "usd_samples" / "creature.usdc"
SHIPPED_K = (4, 8)  # the K values `warpskin warmup --ship` builds the weight solve for


def test_every_module_builds_without_adjoints_and_for_one_cpu_target():
    for module in kernel_modules(SHIPPED_K):
        assert module.options["enable_backward"] is False, module.name
        if "cpu_compiler_flags" in binaries.OPTIONS:
            assert "-march=native" not in module.options["cpu_compiler_flags"].split(), module.name


def _shipped_for_this_warp() -> Path:
    archive = binaries.shipped_archive()
    if not archive.is_file():
        have = sorted(p.stem for p in binaries.SHIPPED.glob("*.zip"))
        pytest.skip(f"no kernels shipped for Warp {wp.config.version} (shipped: {have or 'none'})")
    return archive


def test_the_shipped_binaries_match_the_kernels_sources():
    # Each folder name carries the module's content hash: a kernel edited without
    # `warpskin warmup --ship` afterwards has no shipped binary and would compile again.
    with zipfile.ZipFile(_shipped_for_this_warp()) as z:
        names = set(z.namelist())
    missing = []
    for module in kernel_modules(SHIPPED_K):
        if "cpu_compiler_flags" in binaries.OPTIONS:
            cpu = module.get_module_identifier(block_dim=1)
            if f"{cpu}/{cpu}.meta" not in names or not any(n.startswith(f"{cpu}/") and n.endswith(".o") for n in names):
                missing.append(cpu)
        cuda = module.get_module_identifier()
        for arch in CUDA_ARCHS:
            if f"{cuda}/{cuda}.sm{arch}.cubin" not in names:
                missing.append(f"{cuda} sm{arch}")
    assert not missing, f"run `warpskin warmup --ship`: no shipped binary for {missing}"


@pytest.mark.skipif("cpu_compiler_flags" not in binaries.OPTIONS, reason="this CPU has no portable target")
@pytest.mark.parametrize("device", ["cpu", "cuda:0"])
def test_a_fresh_cache_loads_the_shipped_kernels_and_compiles_nothing(tmp_path, device):
    if device != "cpu" and not wp.is_cuda_available():
        pytest.skip("no CUDA GPU")
    archive = _shipped_for_this_warp()
    before = archive.stat().st_mtime_ns
    cache = tmp_path / "kernels"
    env = {**os.environ, "WARP_CACHE_PATH": str(cache)}
    env.pop("WARPSKIN_KERNELS", None)
    args = [sys.executable, "-m", "warpskin", "decompose", str(SAMPLE), "-o", str(tmp_path / "a.usdc"),
            "--bones", "6", "--iterations", "3", "--device", device, "--quiet"]  # fmt: skip
    done = subprocess.run(args, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert list(cache.rglob("*.o")), "nothing was seeded into the cache"
    # Warp writes a module's generated source only when it compiles it.
    compiled = [*cache.rglob("*.cpp"), *cache.rglob("*.cu")]
    assert not compiled, sorted(p.parent.name for p in compiled)
    assert archive.stat().st_mtime_ns == before  # the package is only read


def test_seeding_adds_only_what_the_cache_lacks(tmp_path, monkeypatch):
    built = tmp_path / "built" / "wp_module_0123abc"
    built.mkdir(parents=True)
    (built / "wp_module_0123abc.meta").write_text("{}")
    (built / "wp_module_0123abc.cpu1.o").write_bytes(b"shipped")
    (built / "wp_module_0123abc.sm1.cubin").write_bytes(b"no card has it")
    (tmp_path / "shipped").mkdir()
    binaries.pack(tmp_path / "built", tmp_path / "shipped" / f"{wp.config.version}.zip")
    cache = tmp_path / "cache"
    (cache / "wp_module_0123abc").mkdir(parents=True)
    (cache / "wp_module_0123abc" / "wp_module_0123abc.meta").write_text("cached")
    monkeypatch.setenv("WARPSKIN_KERNELS", str(tmp_path / "shipped"))
    monkeypatch.setattr(wp.config, "kernel_cache_dir", str(cache))
    monkeypatch.setattr(binaries, "_seeded", False)
    assert binaries.seed_cache() == 1
    assert (cache / "wp_module_0123abc" / "wp_module_0123abc.meta").read_text() == "cached"
    assert (cache / "wp_module_0123abc" / "wp_module_0123abc.cpu1.o").read_bytes() == b"shipped"
    assert not list(cache.rglob("*.part")) and not list(cache.rglob("*.cubin"))
    assert binaries.seed_cache() == 0  # once per process


@pytest.mark.skipif("cpu_compiler_flags" not in binaries.OPTIONS, reason="this CPU has no portable target")
def test_shipping_again_compiles_only_what_the_archive_lacks(tmp_path):
    from warpskin.warmup import ship

    archive = tmp_path / "kernels.zip"
    first, again = [], []
    ship(archive, cuda_archs=(), max_influences=(4,), progress=first.append)
    with zipfile.ZipFile(archive) as z:
        names = set(z.namelist())
        blobs = {n: z.read(n) for n in names}
    modules = kernel_modules((4,))
    assert sorted(first) == sorted(m.name for m in modules)
    for module in modules:
        folder = module.get_module_identifier(block_dim=1)
        assert any(n.startswith(f"{folder}/") and n.endswith(".o") for n in names), folder
    ship(archive, cuda_archs=(), max_influences=(4,), progress=again.append)
    assert again == []  # nothing compiled: every folder's hash still matched
    with zipfile.ZipFile(archive) as z:
        assert {n: z.read(n) for n in z.namelist()} == blobs
    # The modules the archive lacks (here the weight solve for K=8, in both orders) are the only ones compiled.
    more = []
    ship(archive, cuda_archs=(), max_influences=(4, 8), progress=more.append)
    assert sorted(more) == sorted(m.name for m in kernel_modules((8,))[:2])
