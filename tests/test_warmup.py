"""``warpskin warmup`` builds every kernel a usual run needs: afterwards nothing compiles."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import warp as wp

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "usd_samples" / "creature.usdc"


def test_after_warmup_a_run_compiles_nothing(tmp_path):
    cache = tmp_path / "kernels"
    # No shipped binaries: what is in the cache afterwards is what warmup built.
    env = {**os.environ, "WARP_CACHE_PATH": str(cache), "WARPSKIN_KERNELS": str(tmp_path / "none")}

    def warpskin(*args):
        subprocess.run([sys.executable, "-m", "warpskin", *map(str, args), "--quiet"], check=True, env=env)

    def built():
        return {p.name for p in cache.rglob("wp_*") if p.is_dir()}

    warpskin("warmup")
    ahead = built()
    assert any("solve_weights" in name for name in ahead) and any("kernels.common" in name for name in ahead)
    warpskin("decompose", SAMPLE, "-o", tmp_path / "free.usdc", "--bones", 6, "--iterations", 3)
    warpskin("decompose", SAMPLE, "-o", tmp_path / "tree.usdc", "--skeleton", "--bones", 8, "--iterations", 3)
    assert built() == ahead


def test_the_solver_preloads_every_module_its_solve_uses(tmp_path):
    # A fresh cache: constructing the solver compiles its modules side by side (preload); the
    # solve after it must find every module it launches already built.
    cache = tmp_path / "kernels"
    code = (
        "import sys, warpskin\n"
        "from pathlib import Path\n"
        "from warpskin.ssdr import SSDRSolver\n"
        "cache = Path(sys.argv[1])\n"
        "def built(): return {p.name for p in cache.rglob('wp_*') if p.is_dir()}\n"
        "anim = warpskin.load_animation(sys.argv[2])\n"
        "solver = SSDRSolver(anim, 6)\n"
        "ahead = built()\n"
        "assert any('solve_weights' in n for n in ahead), ahead\n"
        "solver.solve(iterations=3)\n"
        "assert built() == ahead, sorted(built() - ahead)\n"
    )
    env = {**os.environ, "WARP_CACHE_PATH": str(cache), "WARPSKIN_KERNELS": str(tmp_path / "none")}
    done = subprocess.run([sys.executable, "-c", code, str(cache), str(SAMPLE)], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    # A second process on that cache builds nothing either: every object the parallel
    # compiles wrote is found under the name a later load looks for.
    files = {p.name for p in cache.rglob("*") if p.is_file()}
    again = subprocess.run([sys.executable, "-m", "warpskin", "decompose", str(SAMPLE), "-o", str(tmp_path / "b.usdc"),
                            "--bones", "6", "--iterations", "3", "--quiet"], env=env, capture_output=True, text=True)  # fmt: skip
    assert again.returncode == 0, again.stderr[-2000:]
    assert {p.name for p in cache.rglob("*") if p.is_file()} == files


@pytest.mark.skipif(not wp.is_cuda_available(), reason="needs a CUDA GPU")
def test_warmup_on_cuda_builds_every_module_not_only_those_its_runs_launch(tmp_path):
    # On CUDA a module is built at its first launch: warmup's tiny runs never reach a
    # split/merge event, so its kernels must be built by warmup itself.
    cache = tmp_path / "kernels"
    env = {**os.environ, "WARP_CACHE_PATH": str(cache), "WARPSKIN_KERNELS": str(tmp_path / "none")}
    subprocess.run([sys.executable, "-m", "warpskin", "warmup", "--device", "cuda:0", "--quiet"], check=True, env=env)
    ahead = {p.name for p in cache.rglob("wp_*") if p.is_dir()}
    assert any("kernels_rebalance" in name for name in ahead), sorted(ahead)
    code = (
        "import warp as wp\n"
        "from warpskin.device import init_warp\n"
        "from warpskin.warmup import kernel_modules\n"
        "wp.force_load(device=init_warp('cuda:0'), modules=kernel_modules())\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, env=env)
    assert {p.name for p in cache.rglob("wp_*") if p.is_dir()} == ahead
