"""A batch's rows and summary files: OUTDIR/batch_summary.csv and .json, :class:`BatchResult`.

One row per item, a dict with the keys of :data:`SUMMARY_COLUMNS` (``status``
one of :data:`PENDING`, :data:`DONE`, :data:`SKIPPED`, :data:`FAILED`,
:data:`INTERRUPTED`; ``error`` one line of text). :class:`Summary` rewrites
the files atomically as items finish; :class:`BatchResult` is what
:func:`warpskin.batch` returns.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

#: OUTDIR/<SUMMARY_STEM>.csv and .json: one row per item.
SUMMARY_STEM = "batch_summary"
#: Columns of the summary, in order.
SUMMARY_COLUMNS: tuple[str, ...] = ("input", "name", "status", "e_rms", "seconds", "worker", "device", "error", "output")
#: Item states: not finished yet, solved now, already done (skipped), failed, cut off by Ctrl-C.
PENDING, DONE, SKIPPED, FAILED, INTERRUPTED = "pending", "done", "skipped", "failed", "interrupted"

_SUMMARY_EVERY_S = 1.0  # while items are skipped, rewrite the summary at most this often


def row(source, name: str, output: Path) -> dict:
    """A pending item's row: every column there, ``output`` the stage's file name
    (several takes' inputs as one text, joined by ``;``)."""
    text = source if isinstance(source, str) else ";".join(source)
    return dict.fromkeys(SUMMARY_COLUMNS, None) | {
        "input": text, "name": name, "status": PENDING, "error": "", "output": output.name,
    }  # fmt: skip


def one_line(text: str) -> str:
    """``text`` on one line, runs of white space as one space (a row's ``error``)."""
    return " ".join(text.split()) if text else ""


def count_statuses(rows: Iterable[dict]) -> dict:
    """``{status: rows with it}``, every status there (0 where none)."""
    counts = dict.fromkeys((DONE, SKIPPED, FAILED, PENDING, INTERRUPTED), 0)
    for entry in rows:
        counts[entry["status"]] += 1
    return counts


class Summary:
    """OUTDIR/batch_summary.csv and .json, rewritten (atomically) as items finish.

    Args:
        outdir: the output folder.
        rows: one row per item (:func:`row`), updated in place.
        meta: the batch's own fields of the JSON file (outdir, device, scheduler, workers).
    """

    def __init__(self, outdir: Path, rows: list[dict], meta: dict):
        self.csv = outdir / f"{SUMMARY_STEM}.csv"
        self.json = outdir / f"{SUMMARY_STEM}.json"
        self.rows = rows
        self.meta = meta
        self.start = time.perf_counter()
        self._written = 0.0

    def counts(self) -> dict:
        return count_statuses(self.rows)

    def seconds(self) -> float:
        return time.perf_counter() - self.start

    def update(self, index: int, entry: dict) -> None:
        """Record a finished item; rewrite the files unless it was a skip that came within
        a second of the last write (a rerun skips hundreds of items in a burst)."""
        self.rows[index] = entry
        if entry["status"] != SKIPPED or time.monotonic() - self._written >= _SUMMARY_EVERY_S:
            self.write(finished=False)

    def write(self, *, finished: bool) -> None:
        from ..io.atomic import atomic_output

        seconds = self.seconds()
        counts = self.counts()
        data = {
            **self.meta,
            "finished": finished,
            "seconds": round(seconds, 3),
            "items": len(self.rows),
            "counts": counts,
            "items_per_minute": round(60.0 * counts[DONE] / seconds, 3) if seconds > 0 else None,
            "rows": self.rows,
        }
        with atomic_output(self.json) as tmp:
            tmp.write_text(json.dumps(data, indent=2) + "\n")
        with atomic_output(self.csv) as tmp:
            with open(tmp, "w", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=SUMMARY_COLUMNS)
                writer.writeheader()
                writer.writerows({k: ("" if r.get(k) is None else r[k]) for k in SUMMARY_COLUMNS} for r in self.rows)
        self._written = time.monotonic()


@dataclass
class BatchResult:
    """What :func:`warpskin.batch` did.

    Attributes:
        rows: one summary row per item, in input order (:data:`SUMMARY_COLUMNS`).
        outdir: the output folder.
        summary_csv, summary_json: the summary files.
        seconds: wall time of the batch (cluster start-up included).
        workers: workers the cluster had when the batch started.
    """

    rows: list[dict]
    outdir: Path
    summary_csv: Path
    summary_json: Path
    seconds: float
    workers: int

    @property
    def counts(self) -> dict:
        return count_statuses(self.rows)

    @property
    def failed(self) -> list[dict]:
        return [entry for entry in self.rows if entry["status"] == FAILED]

    @property
    def ok(self) -> bool:
        """Every item done or skipped."""
        return all(entry["status"] in (DONE, SKIPPED) for entry in self.rows)

    @property
    def items_per_minute(self) -> float:
        """Items solved (not skipped) per minute of wall time."""
        return 60.0 * self.counts[DONE] / self.seconds if self.seconds > 0 else 0.0
