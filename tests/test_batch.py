"""``warpskin batch`` and :func:`warpskin.batch`: many inputs on Dask distributed.

A folder of small samples (tubes of four seeds as USD, one as an OBJ
sequence) plus one bad input runs on one LocalCluster of 2 single-thread
worker processes (module scope, built by :func:`warpskin.batching.local_cluster`
as the command builds it): every good output is valid, the bad one is
reported and the batch goes on; a second run skips everything done; the files
are byte for byte those of ``warpskin decompose`` run one by one; a worker
killed mid-item has its item finished elsewhere; ``--scheduler`` joins the
running cluster by its address; Ctrl-C leaves no partial file. The input, manifest, fingerprint and GPU-assignment logic is tested
without a cluster.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

import dask  # noqa: E402

import warpskin  # noqa: E402
from warpskin import batching, cli, synthetic  # noqa: E402
from warpskin.batching import BatchItem, collect_inputs, cuda_worker_cards, gpu_worker_specs, read_manifest  # noqa: E402
from warpskin.errors import InputError  # noqa: E402
from warpskin.io import validation_errors, write_animation  # noqa: E402
from warpskin.pipeline import DecomposeJob  # noqa: E402
from warpskin.ssdr.solver import ROUND_CAP, TOLERANCE  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CREATURE = ROOT / "usd_samples" / "creature.usdc"
OPTIONS = {"bones": 4, "max_influences": 2, "iterations": 3}
FAST = ["--bones", "4", "--max-influences", "2", "--iterations", "3"]
CONTRACT_KEYS = {"e_rms", "max_error", "vertices", "frames", "bones", "max_influences", "iterations", "seconds", "device"}
GOOD = ["tube_s0", "tube_s1", "tube_s2", "tube_s3", "tube_seq"]


def write_obj_sequence(folder: Path, anim) -> None:
    """The animation as one OBJ file per frame (quads split in two triangles)."""
    import trimesh

    folder.mkdir()
    quads = anim.face_indices.reshape(-1, 4)
    triangles = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    for t, points in enumerate(anim.frames):
        trimesh.Trimesh(points, triangles, process=False).export(folder / f"frame{t}.obj")


def make_samples(folder: Path) -> Path:
    folder.mkdir()
    for seed in range(4):
        write_animation(synthetic.tube(seed=seed)[0], folder / f"tube_s{seed}.usdc")
    write_obj_sequence(folder / "tube_seq", synthetic.tube(frames=12, seed=7)[0])
    (folder / "bad.usda").write_text("this is not a stage\n")
    (folder / "notes.txt").write_text("not an input: ignored\n")
    return folder


def effective_options(options: dict) -> dict:
    """What a fingerprint records of an item's options (the resolved decompose job's)."""
    return DecomposeJob("in.usdc", "out.usda", **options).resolved().solver_options()


def hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def contents(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


@pytest.fixture(scope="module")
def samples(tmp_path_factory) -> Path:
    return make_samples(tmp_path_factory.mktemp("batch") / "samples")


@pytest.fixture(scope="module")
def client():
    """Two worker processes of one thread each, as ``warpskin batch --local 2`` starts them."""
    with batching.local_cluster(2) as cluster, distributed.Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def first_run(samples, client, tmp_path_factory):
    out = tmp_path_factory.mktemp("batch") / "out"
    result = warpskin.batch(samples, out, client=client, **OPTIONS)
    return out, result


# ------------------------------------------------------------ on the cluster


def test_good_outputs_valid_and_the_bad_input_reported(first_run):
    out, result = first_run
    rows = {row["name"]: row for row in result.rows}
    assert sorted(rows) == sorted([*GOOD, "bad"])  # folder order, notes.txt ignored
    assert {name: rows[name]["status"] for name in GOOD} == dict.fromkeys(GOOD, "done")
    assert rows["bad"]["status"] == "failed" and "not a readable USD file" in rows["bad"]["error"]
    assert "\n" not in rows["bad"]["error"] and not result.ok and result.failed == [rows["bad"]]
    for name in GOOD:
        assert validation_errors(out / f"{name}.usda") == [], name
        report = json.loads((out / f"{name}.json").read_text())
        assert CONTRACT_KEYS <= set(report)
        assert (report["bones"], report["max_influences"], report["device"]) == (4, 2, "cpu")
        assert rows[name]["e_rms"] == report["e_rms"] < 5.0
        assert rows[name]["worker"].startswith("tcp://") and rows[name]["seconds"] > 0
        mark = report["fingerprint"]
        assert mark["options"]["iterations"] == 3 and mark["warpskin"] == warpskin.__version__
        assert mark["output_sha256"] == batching.file_sha256(out / f"{name}.usda")
    assert not (out / "bad.usda").exists() and not (out / "bad.json").exists()
    assert hidden(out) == []  # no temporary file left
    assert len({row["worker"] for row in result.rows}) == 2  # both workers took items

    with open(out / "batch_summary.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert [r["name"] for r in table] == [r["name"] for r in result.rows]
    assert set(batching.SUMMARY_COLUMNS) <= set(table[0])
    assert {r["name"]: r["status"] for r in table} == {r["name"]: r["status"] for r in result.rows}
    summary = json.loads((out / "batch_summary.json").read_text())
    assert summary["finished"] and summary["counts"]["done"] == 5 and summary["counts"]["failed"] == 1
    assert summary["workers"] == 2 and len(summary["rows"]) == 6


def test_second_run_skips_everything_done(first_run, samples, client):
    out, _ = first_run
    before = {k: v for k, v in contents(out).items() if not k.startswith("batch_summary")}
    again = warpskin.batch(samples, out, client=client, **OPTIONS)
    status = {row["name"]: row["status"] for row in again.rows}
    assert status == {**dict.fromkeys(GOOD, "skipped"), "bad": "failed"}  # a failed item is tried again
    assert {k: v for k, v in contents(out).items() if not k.startswith("batch_summary")} == before
    assert again.counts["skipped"] == 5 and all(r["e_rms"] is not None for r in again.rows if r["name"] != "bad")


def test_results_equal_decompose_run_one_by_one(first_run, samples, tmp_path):
    out, _ = first_run
    for name in GOOD:
        source = samples / (name if name == "tube_seq" else f"{name}.usdc")
        one = tmp_path / f"{name}.usda"
        report = tmp_path / f"{name}.json"
        assert cli.main(["decompose", str(source), "-o", str(one), *FAST, "--report", str(report), "--quiet"]) == 0
        # Same stage, byte for byte (the worker ran 1 Warp thread, this process all cores).
        assert one.read_bytes() == (out / f"{name}.usda").read_bytes(), name
        mine, theirs = json.loads(report.read_text()), json.loads((out / f"{name}.json").read_text())
        for key in ("e_rms", "max_error", "frame_e_rms", "history", "iterations", "bones", "vertices", "frames"):
            assert mine[key] == theirs[key], (name, key)


def test_a_killed_worker_has_its_item_finished_elsewhere(samples, client, tmp_path):
    items = [BatchItem(str(samples / f"tube_s{s % 4}.usdc"), f"slow{s}") for s in range(6)]
    killed: dict = {}

    def kill_a_busy_worker(row):
        if killed:
            return
        busy = client.run(lambda dask_worker: sorted(str(ts.key) for ts in dask_worker.state.executing))
        pids = client.run(os.getpid)
        address, keys = next(((a, k) for a, k in sorted(busy.items()) if k), (None, []))
        if address is not None:
            killed.update(address=address, keys=keys)
            os.kill(pids[address], signal.SIGKILL)

    # tolerance 0: every one of the 60 rounds runs, so an item lasts long enough to be cut.
    result = warpskin.batch(
        items, tmp_path, client=client, bones=4, max_influences=2, iterations=60, tolerance=0.0, callback=kill_a_busy_worker
    )
    assert killed, "no worker was busy when the first item finished"
    cut = [row for row in result.rows if any(key.startswith(f"warpskin-{row['name']}-") for key in killed["keys"])]
    assert cut and all(row["worker"] != killed["address"] for row in cut)  # run again by another worker
    # An item of the dead worker is solved again, or skipped where the worker had written both
    # its files but not yet told the scheduler.
    assert {row["status"] for row in result.rows} <= {"done", "skipped"}, result.rows
    for row in result.rows:
        assert validation_errors(tmp_path / f"{row['name']}.usda") == []
    assert hidden(tmp_path) == []
    client.wait_for_workers(2, timeout=60)  # the nanny restarts the killed worker


def test_joins_an_existing_cluster_by_its_address(samples, client, tmp_path, capfd):
    # As on a farm: --scheduler tcp://host:port (here the module's cluster, already running).
    inputs = [str(samples / "tube_s0.usdc"), str(samples / "tube_seq")]
    rc = cli.main(["batch", *inputs, "-o", str(tmp_path), "--scheduler", client.scheduler.address, *FAST, "--json"])
    captured = capfd.readouterr()
    assert rc == 0, captured.err
    data = json.loads(captured.out)
    assert data["counts"]["done"] == 2 and data["workers"] == 2
    assert validation_errors(tmp_path / "tube_seq.usda") == []
    assert len(client.scheduler_info()["workers"]) == 2  # the cluster is left running


def test_per_item_options_from_a_manifest_through_the_cli(samples, tmp_path, capfd):
    manifest = tmp_path / "shots.csv"
    manifest.write_text(
        "input,name,bones,max_influences,keep_rest\n"
        f"{samples / 'tube_s0.usdc'},first,3,,\n"
        "samples/tube_s1.usdc,,,1,yes\n"  # relative to the manifest's folder
    )
    (tmp_path / "samples").symlink_to(samples)
    out = tmp_path / "out"
    rc = cli.main(["batch", str(manifest), "-o", str(out), "--local", "1", *FAST, "--format", "usdc"])
    captured = capfd.readouterr()
    assert rc == 0, captured.err
    (line,) = captured.out.splitlines()
    assert line.startswith("warpskin: batch of 2 items: 2 done, 0 skipped, 0 failed;") and "1 workers" in line
    first, second = json.loads((out / "first.json").read_text()), json.loads((out / "tube_s1.json").read_text())
    assert (first["bones"], first["max_influences"]) == (3, 2)  # the manifest's bones, the command's K
    assert (second["bones"], second["max_influences"]) == (4, 1)
    assert "rest_shift" in first and "rest_shift" not in second  # the second keeps its rest points
    assert validation_errors(out / "first.usdc") == [] and (out / "tube_s1.usdc").exists()

    rc = cli.main(["batch", str(manifest), "-o", str(out), "--local", "1", *FAST, "--format", "usdc", "--json"])
    captured = capfd.readouterr()
    assert rc == 0 and json.loads(captured.out)["counts"]["skipped"] == 2


def test_ctrl_c_leaves_no_partial_file_and_a_rerun_finishes(tmp_path):
    shots = tmp_path / "shots"
    shots.mkdir()
    for n in range(6):  # about a second each
        (shots / f"creature{n}.usdc").write_bytes(CREATURE.read_bytes())
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "warpskin", "batch", str(shots), "-o", str(out), "--local", "2",
            "--bones", "8", "--iterations", "30", "--tolerance", "0"]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k != "WARPSKIN_DEBUG"}
    # A session of its own, so that SIGINT can go to the whole group as a terminal's Ctrl-C does.
    run = subprocess.Popen(
        argv, cwd=ROOT, env=env, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and run.poll() is None and not list(out.glob("creature*.json")):
        time.sleep(0.02)  # until the first item is done: its report is there
    os.killpg(run.pid, signal.SIGINT)
    stdout, stderr = run.communicate(timeout=120)
    if run.returncode == 0 and "batch of 6 items" in stdout:
        pytest.skip("the batch finished before Ctrl-C")
    assert run.returncode == 130, stderr
    assert "interrupted" in stderr and "Traceback" not in stderr
    assert hidden(out) == []
    for stage in out.glob("*.usda"):
        assert validation_errors(stage) == [], stage.name  # whatever is there is whole
    summary = json.loads((out / "batch_summary.json").read_text())
    assert not summary["finished"] and summary["counts"]["interrupted"] >= 1
    complete = {p.stem for p in out.glob("creature*.json")}
    assert 1 <= len(complete) < 6

    rerun = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    summary = json.loads((out / "batch_summary.json").read_text())
    assert {r["name"] for r in summary["rows"] if r["status"] == "skipped"} == complete  # only what was left is done
    assert summary["finished"] and summary["counts"]["done"] == 6 - len(complete)


def test_gpu_workers_are_pinned_to_their_cards():
    # Started without a GPU: only the assignment is checked, through each worker's environment.
    with batching.gpu_cluster(["1", "0"], memory_limit="1GB") as cluster, distributed.Client(cluster) as c:
        seen = c.run(lambda dask_worker: (dask_worker.name, os.environ["CUDA_VISIBLE_DEVICES"], dask_worker.state.nthreads))
    assert sorted(seen.values()) == [("gpu0-card1", "1", 1), ("gpu1-card0", "0", 1)]


# ------------------------------------------------------- without a cluster


def test_cuda_worker_cards():
    assert cuda_worker_cards(None, device_count=4) == ["0", "1", "2", "3"]
    assert cuda_worker_cards([2, 0], device_count=4) == ["2", "0"]
    assert cuda_worker_cards(None, device_count=2, workers=4) == ["0", "1", "0", "1"]  # round-robin
    assert cuda_worker_cards(None, device_count=2, visible="5,7") == ["5", "7"]  # physical cards
    assert cuda_worker_cards([1], device_count=2, visible="GPU-aa,GPU-bb") == ["GPU-bb"]
    with pytest.raises(InputError, match="no such CUDA device: cuda:2"):
        cuda_worker_cards([2], device_count=2)
    with pytest.raises(InputError, match="no CUDA device"):
        cuda_worker_cards(None, device_count=0)
    with pytest.raises(InputError, match="twice"):
        cuda_worker_cards([1, 1], device_count=2)
    specs = gpu_worker_specs(["3", "1"], threads=2, memory_limit="4GB")
    assert [s["options"]["env"] for s in specs.values()] == [
        {"CUDA_VISIBLE_DEVICES": "3", "WARPSKIN_THREADS": "2"},
        {"CUDA_VISIBLE_DEVICES": "1", "WARPSKIN_THREADS": "2"},
    ]
    assert all(s["options"]["nthreads"] == 1 and s["options"]["memory_limit"] == "4GB" for s in specs.values())


def test_inputs_from_folders_globs_and_files(samples, tmp_path):
    items = collect_inputs(samples)
    assert [i.name for i in items] == ["bad", "tube_s0", "tube_s1", "tube_s2", "tube_s3", "tube_seq"]
    assert all(os.path.isabs(i.input) and i.options == {} for i in items)
    assert [i.name for i in collect_inputs(str(samples / "tube_s[12].usdc"))] == ["tube_s1", "tube_s2"]
    assert [i.name for i in collect_inputs([samples / "tube_s0.usdc", samples / "tube_seq"])] == ["tube_s0", "tube_seq"]
    with pytest.raises(InputError, match="file not found"):
        collect_inputs(tmp_path / "missing.usdc")
    with pytest.raises(InputError, match="no files match"):
        collect_inputs(str(tmp_path / "*.usdc"))
    assert [i.name for i in collect_inputs(samples / "tube_seq")] == ["tube_seq"]  # a folder of frames: one item
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    (mixed / "frame0.obj").write_text("")
    (mixed / "shot.usda").write_text("")
    with pytest.raises(InputError, match="both USD files and mesh frames"):
        collect_inputs(mixed)
    with pytest.raises(InputError, match="one sequence, one item"):
        collect_inputs(str(samples / "tube_seq" / "*.obj"))
    with pytest.raises(InputError, match="two items would write tube_s0.usda"):
        collect_inputs([samples / "tube_s0.usdc", samples / "tube_s0.usdc"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no USD files"):
        collect_inputs(tmp_path / "empty")


def test_manifests(samples, tmp_path):
    lines = tmp_path / "list.txt"
    lines.write_text(f"# shots\n{samples / 'tube_s0.usdc'}\n\n{samples / 'tube_seq'}\n")
    assert [(i.name, i.options) for i in read_manifest(lines)] == [("tube_s0", {}), ("tube_seq", {})]

    data = {
        "defaults": {"bones": 6},
        "items": [
            "tube_s0.usdc",
            {"input": "frames/horse_*.obj", "skeleton": True, "max-influences": 3},
            {"input": "tube_s1.usdc", "name": "hero", "bones": 8, "tolerance": 0, "rest_frame": None},
        ],
    }
    (tmp_path / "m.json").write_text(json.dumps(data))
    items = read_manifest(tmp_path / "m.json")
    assert [i.name for i in items] == ["tube_s0", "horse", "hero"]
    assert items[0].input == str(tmp_path / "tube_s0.usdc")  # relative to the manifest
    assert items[1].options == {"bones": 6, "skeleton": True, "max_influences": 3}
    assert items[2].options == {"bones": 8, "tolerance": 0.0} and isinstance(items[2].options["tolerance"], float)

    table = tmp_path / "m.csv"
    table.write_text("input,bones,skeleton,fps\na.usdc,12,yes,\nb.usdc,,false,30\n,,,\n")
    assert [(i.name, i.options) for i in read_manifest(table)] == [
        ("a", {"bones": 12, "skeleton": True}),
        ("b", {"skeleton": False, "fps": 30.0}),
    ]
    bad = {
        "bad.csv": ("input,bones\na.usdc,four\n", "line 2: bones must be int"),
        "unknown.csv": ("input,bonez\na.usdc,4\n", "unknown option 'bonez'"),
        "noinput.csv": ("file,bones\na.usdc,4\n", "'input' column"),
        "bad.json": ("[{'input': 1}]", "not valid JSON"),
        "type.json": ('[{"input": "a.usdc", "skeleton": "maybe"}]', "entry 1: skeleton must be true/false"),
        "float.json": ('[{"input": "a.usdc", "bones": 2.5}]', "bones must be int"),
        "empty.txt": ("# nothing\n", "lists no inputs"),
    }
    for name, (text, message) in bad.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(InputError, match=message):
            read_manifest(tmp_path / name)
    # The batch summary's name is taken.
    (tmp_path / "clash.txt").write_text("batch_summary.usdc\n")
    with pytest.raises(InputError, match="summary"):
        collect_inputs(tmp_path / "clash.txt")


def test_fingerprint_follows_content_and_options(samples, tmp_path):
    # The effective options, as run_item records them: the decompose job's, defaults filled in.
    options = effective_options(OPTIONS)
    assert options == {
        "bones": 4, "max_influences": 2, "iterations": 3, "tolerance": TOLERANCE, "seed": 0,
        "skeleton": False, "fixed_lengths": False, "mesh": None, "rest_frame": None, "fps": 24.0,
    }  # fmt: skip
    on_skeleton = effective_options({"skeleton": True})
    # bones chosen from the mesh; the skeleton solve keeps its own cap and tolerance
    assert (on_skeleton["bones"], on_skeleton["iterations"], on_skeleton["tolerance"]) == (None, 40, 1e-3)
    free = effective_options({})
    assert (free["bones"], free["iterations"], free["tolerance"]) == (20, ROUND_CAP, TOLERANCE)
    base = batching.fingerprint(str(samples / "tube_s0.usdc"), options)
    copy = tmp_path / "copy.usdc"
    copy.write_bytes((samples / "tube_s0.usdc").read_bytes())
    assert batching.fingerprint(str(copy), options)["sha256"] == base["sha256"]  # content, not the path
    assert batching.fingerprint(str(samples / "tube_s1.usdc"), options)["sha256"] != base["sha256"]
    assert batching.fingerprint(str(copy), {**options, "seed": 1})["sha256"] != base["sha256"]
    on_gpu = batching.fingerprint(str(copy), options, "cuda:1")["sha256"]
    assert on_gpu != base["sha256"] and on_gpu == batching.fingerprint(str(copy), options, "cuda:0")["sha256"]
    seq = batching.fingerprint(str(samples / "tube_seq"), options)
    assert batching.fingerprint(str(samples / "tube_seq" / "frame*.obj"), options)["sha256"] == seq["sha256"]
    with pytest.raises(InputError, match="file not found"):
        batching.fingerprint(str(tmp_path / "missing.usdc"), options)


def test_run_item_in_process(samples, tmp_path, monkeypatch):
    monkeypatch.setenv("WARPSKIN_THREADS", "1")  # run_item sets it; restored after the test
    spec = {"input": str(samples / "tube_s2.usdc"), "name": "t", "outdir": str(tmp_path), "options": OPTIONS}
    assert batching.run_item(spec)["status"] == "done"
    assert batching.run_item(spec)["status"] == "skipped"
    assert batching.run_item({**spec, "options": {**OPTIONS, "seed": 3}})["status"] == "done"  # new options
    assert batching.run_item({**spec, "options": {**OPTIONS, "seed": 3}})["status"] == "skipped"
    (tmp_path / "t.usda").write_text((tmp_path / "t.usda").read_text() + "\n")  # the stage was touched
    assert batching.run_item({**spec, "options": {**OPTIONS, "seed": 3}})["status"] == "done"
    assert batching.run_item({**spec, "options": {**OPTIONS, "seed": 3}, "force": True})["status"] == "done"
    failed = batching.run_item({**spec, "input": str(samples / "bad.usda"), "name": "b"})
    assert failed["status"] == "failed" and "not a readable USD file" in failed["error"]
    failed = batching.run_item({**spec, "options": {**OPTIONS, "bones": 0}, "name": "z"})
    assert failed["status"] == "failed" and "`bones` must be at least 1" in failed["error"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.json", "t.usda"]


def test_bad_arguments(samples, tmp_path, capfd):
    with pytest.raises(InputError, match="exclude"):
        warpskin.batch(samples, tmp_path, local=2, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(InputError, match="`local` must be at least 1"):
        warpskin.batch(samples, tmp_path, local=0)
    with pytest.raises(InputError, match="`gpus` needs `device` cuda"):
        warpskin.batch(samples, tmp_path, gpus=[0])
    with pytest.raises(InputError, match="output folder holds inputs"):
        warpskin.batch(samples, samples)
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        with pytest.raises(InputError, match="cannot reach the Dask scheduler"):
            warpskin.batch(samples / "tube_s0.usdc", tmp_path / "o", scheduler="tcp://127.0.0.1:9")
    rc = cli.main(["batch", str(tmp_path / "missing"), "-o", str(tmp_path / "out")])
    err = capfd.readouterr().err
    assert rc == 2 and err.startswith("warpskin: error: file not found") and len(err.splitlines()) == 1
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["batch", str(samples), "-o", str(tmp_path), "--local", "2", "--scheduler", "tcp://x:1"])
    assert exit_info.value.code == 2
