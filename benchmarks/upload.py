"""Frames to the card: one plain copy from pageable memory against warpskin's staged upload.

    python benchmarks/upload.py --device cuda:0 --frames 1000 --vertices 1000000 --chunk-mib 32 128 --out DIR

Times ``wp.array(frames)`` (the driver stages a pageable copy itself) and
:func:`warpskin.problem.frames_to_device` (pinned buffers filled by the host's
cores while the card copies; each ``--chunk-mib`` a staging buffer size, the
first one :data:`warpskin.problem.UPLOAD_CHUNK_BYTES`), alternated, on the same
float32 [T, N, 3] array, and checks that both arrive bit for bit. A call
allocates its pinned buffers, and that time counts (``alloc_seconds``: three
buffers of each size alone). Writes ``upload.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--vertices", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--chunk-mib", type=int, nargs="*", default=[], help="more staging buffer sizes to time")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)

    import numpy as np
    import warp as wp

    from compare import machine
    from warpskin import problem
    from warpskin.device import init_warp
    from warpskin.resources import cpu_threads

    device = init_warp(args.device)
    rng = np.random.default_rng(0)
    # Random rows tiled: every page written (no first-touch cost inside a timed copy), quickly.
    block = rng.normal(size=(1, min(args.vertices, 65536), 3)).astype(np.float32)
    frames = np.tile(block, (args.frames, -(-args.vertices // block.shape[1]), 1))[:, : args.vertices].copy()
    frames[:, :, 0] += np.arange(args.frames, dtype=np.float32)[:, None]
    def staged(chunk: int):
        def way():
            problem.UPLOAD_CHUNK_BYTES = chunk
            return problem.frames_to_device(frames, device)

        return way

    default = problem.UPLOAD_CHUNK_BYTES
    chunks = [default] + [m << 20 for m in args.chunk_mib if m << 20 != default]
    ways = {"plain": lambda: wp.array(frames, dtype=wp.vec3, device=device)}
    ways.update({"staged" if c == default else f"staged_{c >> 20}mib": staged(c) for c in chunks})
    alloc = {}
    for c in chunks if device.is_cuda else []:
        start = time.perf_counter()
        stages = [wp.empty(c // 12, dtype=wp.vec3, device="cpu", pinned=True) for _ in range(3)]
        alloc[f"{c >> 20}mib"] = round(time.perf_counter() - start, 4)
        del stages
    seconds: dict[str, list[float]] = {k: [] for k in ways}
    for _ in range(args.repeats):
        for name, way in ways.items():
            wp.synchronize_device(device)
            start = time.perf_counter()
            arr = way()
            wp.synchronize_device(device)
            seconds[name].append(time.perf_counter() - start)
            del arr
    problem.UPLOAD_CHUNK_BYTES = default
    same = bool(np.array_equal(problem.frames_to_device(frames, device).numpy(), frames))
    gib = frames.nbytes / 2**30
    out = {
        "command": "python benchmarks/upload.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": machine(), "device": device.name, "host_threads": cpu_threads(), "gib": gib,
        "seconds": {k: [round(s, 4) for s in v] for k, v in seconds.items()},
        "best_gib_per_s": {k: round(gib / min(v), 2) for k, v in seconds.items()},
        "alloc_seconds": alloc,
        "bit_for_bit": same,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "upload.json").write_text(json.dumps(out, indent=1))
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
