"""warpskin against Dem Bones (py-dem-bones) on the same data, side by side.

For each sequence and bone count, in one run on one machine:

* warpskin: the whole ``warpskin decompose`` command in a subprocess (start-up,
  loading, solving and writing included); its E_RMS is measured by re-skinning
  the written file with OpenUSD's own ``UsdSkel.BakeSkinning``.
* warpskin, warm: ``warpskin.decompose`` called twice in one subprocess, the
  second call timed: the solve without a process's one-off costs (CUDA
  context, loading the compiled kernels), as in a batch of many files.
* Dem Bones: ``py_dem_bones`` in a subprocess; the time is its compute alone
  (the call to ``solve_skinning``), E_RMS from its weights and transforms.
  It runs with its own defaults (read back from the solver and recorded:
  weightsSmooth 1e-4, transAffine 10, 5 transform sweeps and 3 weight passes
  per iteration, 10 init rounds); ``--dembones-smooth-off`` adds rows with
  weightsSmooth 0, so that the error comparison is like for like (warpskin
  runs no regulariser: 2 transform sweeps and 1 exact weight solve per round).

Both with the same bone count and K influences. Dem Bones runs ``--iterations``
(30); warpskin runs its own stopping rule (a round gaining under 1e-2 of the
squared error ends it, at most 100 rounds) unless ``--warpskin-iterations``
caps it, and the table says how many rounds each ran; peak memory
is each subprocess's maximum resident set (for the warpskin command, the larger
of the job's and its helper process's, which loads and writes the files:
``warpskin.helper``; the two together hold more). Besides the totals, each row has
the time to quality: Dem Bones' time to its plateau (the first iteration
within 1% of its final error), warpskin's time to reach Dem Bones' final
error (upload and initialisation included; for the command, everything but
the rounds after that point), and the bones each really used (any weight).
Writes ``results.json``, ``results.md`` and PNG plots into ``--out``.

    pip install -e .[bench]
    python benchmarks/compare.py --sets horse_gallop samba --bones 30
    python benchmarks/compare.py --sets horse_gallop samba --bones 30 --dembones-smooth-off --repeats 3
    python benchmarks/compare.py            # the full sweep of issue 5
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy
sys.path.insert(0, str(HERE))
from peak import own_peak_mib, run_measured as peak_run  # noqa: E402
DATA = HERE.parents[1] / "shared" / "data"
SETS = ("horse_gallop", "samba", "dembones_bone")
BONES = (10, 20, 30, 50, 100)
#: Dem Bones' settings recorded with its results (its defaults unless a row says otherwise).
SETTINGS = ("weightsSmooth", "weightsSmoothStep", "transAffine", "transAffineNorm", "nTransIters", "nWeightsIters",
            "nInitIters")  # fmt: skip
#: Dem Bones' plateau: the first iteration within this fraction of its final error.
PLATEAU = 0.01


def time_to_quality(row: dict, peer: str = "dembones") -> dict:
    """Dem Bones' seconds to its plateau, warpskin's to Dem Bones' final error (solve and command)."""
    w, d = row["warpskin"], row.get(peer, {})
    if "history" not in d or "history" not in w:
        return {}
    final = d["e_rms"]
    clock = d["history_seconds"]
    # The curve comes from one-iteration compute() calls, which each pay some set-up again: it gives
    # the shape, the one full solve the time (its seconds in proportion).
    plateau = next(s for e, s in zip(d["history"], clock) if e <= (1 + PLATEAU) * d["history"][-1])
    plateau = d["seconds"] * plateau / clock[-1]
    out = {"peer_plateau_seconds": plateau, "peer_final_e_rms": final}
    # warpskin's loop history is in its own normalised units, the same E_RMS as the file's (to 1e-4).
    hit = next((i for i, e in enumerate(w["history"]) if e <= final), None)
    if hit is not None:
        reached = w["history_seconds"][hit]
        out["warpskin_rounds_to_peer"] = hit + 1
        out["warpskin_solve_to_peer"] = w["fixed_seconds"] + reached
        out["warpskin_command_to_peer"] = w["seconds"] - (w["iterate_seconds"] - reached)
        out["ratio_solve"] = plateau / out["warpskin_solve_to_peer"]
        out["ratio_command"] = plateau / out["warpskin_command_to_peer"]
    return out


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{cpu}, {cores} cores, Python {platform.python_version()}"


def gpu_name(device: str) -> str:
    """`` (NVIDIA H100 80GB HBM3)`` for a CUDA device, else empty."""
    if not device.startswith("cuda"):
        return ""
    try:
        names = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"], capture_output=True, text=True)
        return f" ({names.stdout.splitlines()[0].strip()})" if names.stdout.strip() else ""
    except OSError:
        return ""


def run_measured(cmd: list[str]) -> tuple[float, float, str, int]:
    """Run ``cmd``; returns (wall seconds, its peak RSS in MiB, stdout, exit status)
    (measured from a small wrapper process: :mod:`peak`)."""
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        wall, peak, rc = peak_run(cmd, stdout=out, stderr=err, text=True)
        out.seek(0)
        err.seek(0)
        if rc != 0:
            sys.stderr.write(err.read())
        return wall, peak, out.read(), rc


def run_warpskin(path: Path, bones: int, k: int, iterations: int | None, device: str, workdir: Path) -> dict:
    """The whole command; ``iterations`` None: warpskin's own default stop."""
    out = workdir / f"{path.stem}_{bones}.usdc"
    report = workdir / f"{path.stem}_{bones}.json"
    cmd = [
        sys.executable, "-m", "warpskin", "decompose", str(path), "-o", str(out), "--bones", str(bones),
        "--max-influences", str(k), "--device", device, "--report", str(report), "--quiet",
    ] + ([] if iterations is None else ["--iterations", str(iterations)])
    wall, peak, _, rc = run_measured(cmd)
    if rc != 0:
        return {"error": f"exit {rc}"}
    rep = json.loads(report.read_text())
    from warpskin.io import bake_points, load_animation, load_skinned
    from warpskin.metrics import reconstruction_error

    anim = load_animation(path)
    _, baked = bake_points(out, anim.time_codes)
    stats = reconstruction_error(anim.frames, baked, anim.bbox_diagonal())
    written = load_skinned(out).skinning
    return {
        "bones_used": int(np.unique(written.indices[written.weights > 0]).size),
        "fixed_seconds": rep.get("upload_seconds", 0.0) + rep.get("init_seconds", 0.0),
        "iterate_seconds": rep.get("iterate_seconds"),
        "seconds": wall,
        "solve_seconds": rep.get("solve_seconds", rep["seconds"]),
        "e_rms": stats.e_rms,
        "e_rms_report": rep["e_rms"],
        "max_error": stats.max_error,
        "iterations": rep["iterations"],
        "stopped_by": rep.get("stopped_by"),
        "history": rep["history"],
        "history_seconds": rep["history_seconds"],
        "peak_mib": peak,
        "device": rep["device"],
    }


def median_run(results: list[dict]) -> dict:
    """The run of median ``seconds`` (the lower middle one of an even count), with every
    run's seconds as ``seconds_all``; one run as it is."""
    ok = [r for r in results if "seconds" in r]
    if len(results) == 1 or not ok:
        return results[0]
    ok.sort(key=lambda r: r["seconds"])
    return ok[(len(ok) - 1) // 2] | {"seconds_all": [r["seconds"] for r in results if "seconds" in r]}


def run_dembones(path: Path, bones: int, k: int, iterations: int, smooth: float | None = None) -> dict:
    extra = [] if smooth is None else [smooth]
    return _run_worker("dembones", path, bones, k, iterations, *extra)


def run_warm(path: Path, bones: int, k: int, iterations: int | None, device: str) -> dict:
    return _run_worker("warm", path, bones, k, iterations or 0, device)  # 0: warpskin's default stop


def _run_worker(kind: str, path: Path, *params) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", kind, str(path), *map(str, params)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"exit {proc.returncode}"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def worker(argv: list[str]) -> None:
    """Subprocess entry: one measured job (argv[0]: "dembones" or "warm"), one JSON line on stdout."""
    path, bones, k, iterations = Path(argv[1]), int(argv[2]), int(argv[3]), int(argv[4])
    from warpskin.io import load_animation

    anim = load_animation(path)
    if argv[0] == "warm":
        import warpskin

        opts = dict(bones=bones, max_influences=k, seed=0, device=argv[5]) | ({"iterations": iterations} if iterations else {})
        warpskin.decompose(anim, **opts)
        report = warpskin.decompose(anim, **opts).report
        print(json.dumps({"seconds": report.seconds, "e_rms": report.e_rms, "iterations": report.iterations}))
        return
    import py_dem_bones as pdb
    from py_dem_bones import portable

    counts = anim.face_counts
    faces = np.split(anim.face_indices, np.cumsum(counts)[:-1])
    rest = anim.rest.astype(np.float64)
    frames = anim.frames.astype(np.float64)
    numbers = [a for a in argv[5:] if not a.startswith("--")]
    smooth = float(numbers[0]) if numbers else None

    def configured(solver):
        if smooth is not None:
            solver.weightsSmooth = smooth
        return solver

    # Per-iteration curve: the same solver run one iteration at a time.
    # The clock counts compute() only: reading the result back and measuring
    # the error between iterations is the benchmark's cost, not Dem Bones'.
    curve, clock, elapsed = [], [], 0.0
    with_curve = "--no-curve" not in argv
    solver = configured(portable._prepare_solver(rest, frames, bones, faces=faces, max_influences=k, iterations=1))
    settings = {name: getattr(solver, name) for name in SETTINGS}
    for _ in range(iterations if with_curve else 0):
        start = time.perf_counter()
        solver.compute()
        elapsed += time.perf_counter() - start
        clock.append(elapsed)
        r = portable._read_skinning_result(solver)
        curve.append(_erms(anim, rest, frames, r))
    full = configured(portable._prepare_solver(rest, frames, bones, faces=faces, max_influences=k,
                                                iterations=iterations))  # fmt: skip
    start = time.perf_counter()
    result = pdb.solve_skinning(rest, frames, bones, faces=faces, max_influences=k, iterations=iterations,
                                solver=full)  # fmt: skip
    seconds = time.perf_counter() - start
    e = _erms(anim, rest, frames, result, full=True)
    print(json.dumps({
        "seconds": seconds, "e_rms": e[0], "max_error": e[1], "iterations": iterations,
        "bones_used": int((np.abs(result.weights) > 0).any(axis=1).sum()),
        "history": curve, "history_seconds": clock, "peak_mib": own_peak_mib(), "settings": settings,
    }))


def _erms(anim, rest, frames, result, full=False):
    from warpskin.metrics import reconstruction_error

    w = result.weights  # [B, N]
    m = result.transforms[:, :, :3, :]  # [T, B, 3, 4]
    vh = np.concatenate([rest, np.ones((rest.shape[0], 1))], axis=1)
    pred = np.zeros_like(frames)
    # Dem Bones' weights are sparse: loop over bones, not vertices.
    for j in range(w.shape[0]):
        nz = np.flatnonzero(w[j])
        if nz.size:
            pred[:, nz] += w[j, nz, None] * np.einsum("tij,nj->tni", m[:, j], vh[nz])
    stats = reconstruction_error(frames, pred, anim.bbox_diagonal())
    return (stats.e_rms, stats.max_error) if full else stats.e_rms


PEERS = (("dembones", "Dem Bones (its defaults)"), ("dembones_smooth_off", "Dem Bones, weightsSmooth 0"))


def table(rows: list[dict], title: str) -> str:
    """Totals per row and peer, then the time to quality."""
    lines = [
        f"### {title}",
        "",
        "| sequence | V | T | bones | peer | warpskin E_RMS | peer E_RMS | bones used (warpskin / peer) | warpskin s (command) "
        "| warpskin s (solve) | warpskin s (warm solve) | peer s (compute) | speed-up (command / solve / warm) "
        "| peer s to its plateau | warpskin s to the peer's error (solve / command) | time-to-quality speed-up (solve / command) "
        "| warpskin MiB | peer MiB | rounds: warpskin (ended by) / peer |",
        "|" + "---|" * 19,
    ]
    for r in rows:
        w = r["warpskin"]
        if "error" in w:
            lines.append(f"| {r['set']} | {r['vertices']} | {r['frames']} | {r['bones']} | | {w['error']} |" + " |" * 13)
            continue
        warm = r.get("warm", {})
        for key, label in PEERS:
            if key not in r:
                continue
            d = r[key]
            if "e_rms" not in d:
                lines.append(f"| {r['set']} | {r['vertices']} | {r['frames']} | {r['bones']} | {label} | "
                             f"{w['e_rms']:.3f} | {d.get('error', '-')} |" + " |" * 12)  # fmt: skip
                continue
            q = time_to_quality(r, key)
            speed = f"{d['seconds'] / w['seconds']:.1f}x / {d['seconds'] / w['solve_seconds']:.1f}x"
            speed += f" / {d['seconds'] / warm['seconds']:.1f}x" if "seconds" in warm else " / -"
            reach = (f"{q['warpskin_solve_to_peer']:.2f} / {q['warpskin_command_to_peer']:.2f} "
                     f"(round {q['warpskin_rounds_to_peer']})") if "ratio_solve" in q else "not reached"  # fmt: skip
            ttq = f"{q['ratio_solve']:.1f}x / {q['ratio_command']:.1f}x" if "ratio_solve" in q else "-"
            ws = f"{warm['seconds']:.3f}" if "seconds" in warm else "-"
            lines.append(
                f"| {r['set']} | {r['vertices']} | {r['frames']} | {r['bones']} | {label} | {w['e_rms']:.3f} | "
                f"{d['e_rms']:.3f} | {w.get('bones_used', '-')} / {d.get('bones_used', '-')} | {w['seconds']:.2f} | "
                f"{w['solve_seconds']:.2f} | {ws} | {d['seconds']:.2f} | {speed} | {q.get('peer_plateau_seconds', 0):.2f} | "
                f"{reach} | {ttq} | {w.get('peak_mib', 0):.0f} | {d.get('peak_mib', 0):.0f} | "
                f"{w['iterations']} ({w.get('stopped_by') or '-'}) / {d.get('iterations', '-')} |"
            )
    return "\n".join(lines) + "\n"


def plots(rows: list[dict], out: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib missing: no plots (pip install -e .[bench])")
        return
    sets = sorted({r["set"] for r in rows})
    for key, ylabel, name in (("seconds", "seconds", "seconds_vs_bones.png"), ("e_rms", "E_RMS", "erms_vs_bones.png")):
        fig, axes = plt.subplots(1, len(sets), figsize=(5 * len(sets), 4), squeeze=False)
        for ax, s in zip(axes[0], sets):
            sub = [r for r in rows if r["set"] == s]
            for tool, style in (("warpskin", "o-"), ("dembones", "s--")):
                pts = [(r["bones"], r[tool][key]) for r in sub if key in r.get(tool, {})]
                if pts:
                    ax.plot(*zip(*pts), style, label=tool)
            ax.set_title(s)
            ax.set_xlabel("bones")
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
            ax.legend()
        fig.tight_layout()
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
    fig, axes = plt.subplots(1, len(sets), figsize=(5 * len(sets), 4), squeeze=False)
    for ax, s in zip(axes[0], sets):
        for r in (r for r in rows if r["set"] == s):
            for tool, style in (("warpskin", "-"), ("dembones", "--")):
                res = r.get(tool, {})
                if res.get("history"):
                    ax.plot(res["history_seconds"], res["history"], style, label=f"{tool} B={r['bones']}")
        ax.set_title(f"{s}: E_RMS against time")
        ax.set_xlabel("seconds into the iterations")
        ax.set_ylabel("E_RMS")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "erms_vs_time.png", dpi=100)
    plt.close(fig)


def iteration_text(args) -> str:
    own = args.warpskin_iterations
    if own is None:
        return f"warpskin to its tolerance (1e-2, at most 100 rounds), Dem Bones {args.iterations} iterations"
    if own == args.iterations:
        return f"{own} iterations"
    return f"warpskin {own} iterations, Dem Bones {args.iterations}"


def write_results(rows: list[dict], args) -> str:
    """Write results.md and results.json into ``args.out``; returns the markdown."""
    settings = next((r["dembones"]["settings"] for r in rows if "settings" in r.get("dembones", {})), None)
    title = (
        f"K={args.max_influences}, {iteration_text(args)}, warpskin on {args.device}{gpu_name(args.device)}; "
        f"machine: {machine()}; warpskin: no regulariser, 2 transform sweeps + 1 exact weight solve a round; "
        f"Dem Bones: {settings}"
        + (f"; seconds: each side's median of {args.repeats} runs, alternated (each repeat starts with the next side)"
           if getattr(args, "repeats", 1) > 1 else "")
    )
    md = table(rows, title)
    (args.out / "results.md").write_text(md)
    meta = vars(args) | {"data": str(args.data), "out": str(args.out)}
    (args.out / "results.json").write_text(json.dumps({"machine": machine(), "args": meta, "rows": rows}, indent=1, default=str))
    return md


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--worker":
        worker(argv[1:])
        return 0
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, default=DATA, help="folder of the sequences (default ../shared/data)")
    p.add_argument("--sets", nargs="+", default=list(SETS))
    p.add_argument("--bones", nargs="+", type=int, default=list(BONES))
    p.add_argument("--max-influences", type=int, default=4)
    p.add_argument("--iterations", type=int, default=30)
    p.add_argument(
        "--warpskin-iterations", type=int,
        help="cap warpskin's rounds at this count (default: its own stopping rule, by the tolerance)",
    )
    p.add_argument("--device", default="cpu")
    p.add_argument("--no-dembones", action="store_true", help="skip the peer (e.g. when py-dem-bones is missing)")
    p.add_argument("--no-warm", action="store_true", help="skip the warm in-process solve (a second run per row)")
    p.add_argument("--dembones-smooth-off", action="store_true",
                   help="also run Dem Bones with weightsSmooth 0 (no regulariser, like warpskin)")  # fmt: skip
    p.add_argument("--repeats", type=int, default=1,
                   help="run warpskin's command and each Dem Bones solve this many times, back to back, and "
                        "keep each side's median run (its seconds over all runs recorded): a noisy machine")  # fmt: skip
    p.add_argument("--out", type=Path, default=HERE / "results")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    import warpskin
    from command_time import compile_bytecode
    from warpskin.io import load_animation

    # The command's package with its bytecode written and Warp's kernel cache warm, as for
    # any installed user (command_time.compile_bytecode); then one throw-away run.
    compile_bytecode(Path(warpskin.__file__).resolve().parent.parent)
    first = args.data / f"{args.sets[0]}.usdc"
    with tempfile.TemporaryDirectory() as tmp:
        run_warpskin(first, min(args.bones), args.max_influences, 2, args.device, Path(tmp))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.sets:
            path = args.data / f"{name}.usdc"
            if not path.exists():
                print(f"skip {name}: {path} not found")
                continue
            anim = load_animation(path)
            for b in args.bones:
                row = {"set": name, "vertices": anim.vertex_count, "frames": anim.frame_count, "bones": b}
                own = args.warpskin_iterations
                sides = [("warpskin", lambda: run_warpskin(path, b, args.max_influences, own, args.device, Path(tmp)))]
                if not args.no_dembones:
                    sides.append(("dembones", lambda: run_dembones(path, b, args.max_influences, args.iterations)))
                    if args.dembones_smooth_off:
                        sides.append(("dembones_smooth_off",
                                      lambda: run_dembones(path, b, args.max_influences, args.iterations, 0.0)))
                runs: dict[str, list] = {}
                for repeat in range(max(args.repeats, 1)):
                    # Alternated, so that the machine's load of the moment falls on every side alike,
                    # and each repeat starts with the next side: on the 2-core machine the run that
                    # came first after other work was 5-10% faster (benchmarks/command_time.py, s28).
                    turn = repeat % len(sides)
                    for side, run in sides[turn:] + sides[:turn]:
                        runs.setdefault(side, []).append(run())
                row.update({side: median_run(results) for side, results in runs.items()})
                if not args.no_warm:
                    row["warm"] = run_warm(path, b, args.max_influences, own, args.device)
                rows.append(row)
                write_results(rows, args)  # after every row: a run cut short still leaves its table
                w, d = row["warpskin"], row.get("dembones", {})
                print(
                    f"{name} B={b}: warpskin E_RMS {w.get('e_rms', float('nan')):.3f} in {w.get('seconds', float('nan')):.2f} s"
                    + (f" | Dem Bones E_RMS {d['e_rms']:.3f} in {d['seconds']:.2f} s" if "e_rms" in d else ""),
                    flush=True,
                )
    md = write_results(rows, args)
    plots(rows, args.out)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
