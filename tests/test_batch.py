"""``branchfilter batch`` and ``branchfilter.batch.run``: items, outputs, resume, the engines.

The model is the red-minus-blue fixture of test_pipeline, the inputs a few tiny images, one
tiny Motion-JPEG video and a corrupt file. ``test_the_ray_engine_*`` starts a local Ray (in a
subprocess, as a user would) and compares every output with the local engine's.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest

from branchfilter import Pipeline, batch
from branchfilter.batch import COLUMNS, PipelineOptions, collect_items
from branchfilter.cli import RUN_FRAME_FILES, main
from test_cli_run import scene, write_rgb, write_video
from test_pipeline import build_model

OPTIONS = ["--min-area", "5"]


@pytest.fixture
def model(tmp_path: Path) -> Path:
    return build_model(tmp_path / "model.onnx")


def make_inputs(root: Path) -> Path:
    """``root/in``: a/x.png, a/clip.avi (4 frames), b/x.png and b/x.jpg (equal names), a
    corrupt b/bad.png, and a hidden file and a text file that are not inputs."""
    folder = root / "in"
    (folder / "a").mkdir(parents=True)
    (folder / "b").mkdir()
    write_rgb(folder / "a" / "x.png", scene())
    write_video(folder / "a" / "clip.avi", frames=4)
    write_rgb(folder / "b" / "x.png", scene(shift=5))
    write_rgb(folder / "b" / "x.jpg", scene(shift=9))
    (folder / "b" / "bad.png").write_bytes(b"not a PNG")
    write_rgb(folder / "b" / ".hidden.png", scene())
    (folder / "b" / "notes.txt").write_text("not an input\n", encoding="utf-8")
    return folder


ITEMS = ["a/clip.avi", "a/x.png", "b/bad.png", "b/x.jpg", "b/x.png"]


def outputs(out: Path) -> dict[str, Any]:
    """Every item output under ``out``: PNGs by hash, frame records by what does not depend on
    the run (statistics, shape, input, frame, parameters, model), other files by name."""
    found: dict[str, Any] = {}
    for path in sorted(out.rglob("*")):
        rel = path.relative_to(out).as_posix()
        if path.is_dir() or rel.startswith(".batch/") or rel.startswith("summary."):
            continue
        if path.suffix == ".png":
            found[rel] = hashlib.sha256(path.read_bytes()).hexdigest()
        elif path.suffix == ".json" and path.name != "run.json":
            record = json.loads(path.read_text(encoding="utf-8"))
            # "health": a video's frames are filtered temporally, as by run.
            keys = ("input", "frame", "shape", "stats", "params", "model", "health")
            found[rel] = {k: record.get(k) for k in keys}
        else:
            found[rel] = path.name
    return found


def steady(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Summary rows without what differs between runs (timings, worker)."""
    return [
        {k: v for k, v in row.items() if not k.endswith("_ms") and k != "worker"} for row in rows
    ]


def test_each_item_gets_what_run_writes_under_its_relative_path(
    tmp_path: Path, model: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = make_inputs(tmp_path)
    out = tmp_path / "out"
    code = main(["batch", str(folder), "-o", str(out), "--model", str(model), *OPTIONS])
    assert code == 2  # the corrupt file
    captured = capsys.readouterr()
    assert f"branchfilter: error: cannot read {folder / 'b' / 'bad.png'} as an image" in (
        captured.err
    )
    assert "5 items: 5 run (7 frames), 0 resumed, 1 failed" in captured.out

    # Per item, exactly the files of 'branchfilter run FILE', bit for bit.
    for rel in ("a/x.png", "b/x.png", "b/x.jpg", "a/clip.avi"):
        alone = tmp_path / "run" / rel
        args = ["run", str(folder / rel), "-o", str(alone), "--model", str(model), *OPTIONS]
        assert main(args) == 0
        expected = outputs(alone)
        assert {k: v for k, v in outputs(out).items() if k.startswith(rel + "/")} == {
            f"{rel}/{k}": v for k, v in expected.items()
        }
    assert sorted(p.name for p in (out / "a" / "x.png").iterdir()) == sorted(
        ["run.json", *(f"x{suffix}" for suffix in RUN_FRAME_FILES)]
    )
    assert (out / "a" / "clip.avi" / "clip_overlay.mp4").is_file()
    assert not (out / "b" / "bad.png").exists() and not (out / "b" / ".hidden.png").exists()
    assert not list(out.rglob(".*.partial.*"))

    # The summary: one row per frame and one for the corrupt file, in the items' order.
    with (out / "summary.csv").open(encoding="utf-8", newline="") as file:
        table = list(csv.DictReader(file))
    parquet = pq.read_table(out / "summary.parquet").to_pylist()
    assert list(table[0]) == list(COLUMNS) == pq.read_schema(out / "summary.parquet").names
    assert [r["item"] for r in parquet] == [*["a/clip.avi"] * 4, *ITEMS[1:]]
    assert [r["item"] for r in table] == [r["item"] for r in parquet]
    assert [r["frame"] for r in parquet[:4]] == [0, 1, 2, 3] and parquet[4]["frame"] is None
    bad = parquet[5]
    assert bad["status"] == "failed" and "cannot read" in bad["error"]
    assert bad["mask_pixels"] is None and table[5]["mask_pixels"] == ""
    for row in parquet[:5] + parquet[6:]:
        record = json.loads((out / row["item"] / f"{row['name']}.json").read_text())
        assert row["status"] == "ok" and row["error"] == "" and not row["resumed"]
        assert [row["height"], row["width"]] == record["shape"] == [60, 80]
        assert all(row[k] == v for k, v in record["stats"].items())
        assert row["inference_ms"] == record["timings_ms"]["inference"]
        assert row["write_ms"] == record["timings_ms"]["write"]


def test_items_come_from_files_folders_and_globs(tmp_path: Path) -> None:
    folder = make_inputs(tmp_path)
    assert [item.rel for item in collect_items([folder])] == ITEMS
    (folder / "deep" / "er").mkdir(parents=True)
    write_rgb(folder / "deep" / "er" / "frame_10.png", scene())
    write_rgb(folder / "deep" / "er" / "frame_2.png", scene())
    items = collect_items([str(folder / "**" / "*.png"), folder / "a" / "x.png"])
    # Relative to the folder the inputs share; natural order; a file found twice counts once.
    assert [item.rel for item in items] == [
        "a/x.png",
        "b/bad.png",
        "b/x.png",
        "deep/er/frame_2.png",
        "deep/er/frame_10.png",
    ]
    assert all(item.source.is_absolute() and item.kind == "image" for item in items)
    assert [i.rel for i in collect_items([folder / "a" / "clip.avi"])] == ["clip.avi"]
    assert collect_items([folder / "a"])[0].kind == "video"
    both = collect_items([folder / "a", folder / "b"])
    assert [item.rel for item in both][:2] == ["a/clip.avi", "a/x.png"]
    # Outputs inside an input folder are not inputs.
    (folder / "b" / "out").mkdir()
    write_rgb(folder / "b" / "out" / "y.png", scene())
    assert "b/out/y.png" not in [i.rel for i in collect_items([folder], folder / "b" / "out")]

    with pytest.raises(FileNotFoundError, match="no such file or folder"):
        collect_items([tmp_path / "missing"])
    with pytest.raises(FileNotFoundError, match="no file matches"):
        collect_items([str(tmp_path / "*.webp")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no image or video files"):
        collect_items([tmp_path / "empty"])


def test_resume_skips_complete_items_and_redoes_the_rest(tmp_path: Path, model: Path) -> None:
    folder = make_inputs(tmp_path)
    out = tmp_path / "out"
    first = batch.run([folder], out, model=model, min_area=5, threads_per_worker=1)
    assert (first.items, first.resumed, first.failed, first.frames) == (5, 0, 1, 7)
    assert first.exit_code == 2
    expected = outputs(out)
    markers = {rel: out / ".batch" / f"{rel}.json" for rel in ITEMS}
    assert [rel for rel, path in markers.items() if not path.exists()] == ["b/bad.png"]

    again = batch.run([folder], out, model=model, min_area=5, resume=True)
    assert (again.resumed, again.frames, again.failed) == (4, 0, 1)  # the failed one is retried
    assert steady(again.rows) == [
        {**row, "resumed": row["status"] == "ok"} for row in steady(first.rows)
    ]

    # An output gone, a marker cut short, an input changed: those items are done again.
    (out / "a" / "x.png" / "x_overlay.png").unlink()
    markers["b/x.png"].write_text(markers["b/x.png"].read_text()[:50])
    write_rgb(folder / "b" / "x.jpg", scene(shift=11))
    os.utime(folder / "b" / "x.jpg", ns=(1, 1))  # a new modification time
    third = batch.run([folder], out, model=model, min_area=5, resume=True)
    assert third.resumed == 1 and third.frames == 3
    assert [r["item"] for r in third.rows if r["resumed"]] == ["a/clip.avi"] * 4
    changed = {k: v for k, v in outputs(out).items() if expected.get(k) != v}
    assert {"b/x.jpg/x_mask.png", "b/x.jpg/x.json"} <= set(changed)
    assert {key.rsplit("/", 1)[0] for key in changed} == {"b/x.jpg"}

    # Other parameters: nothing is trusted.
    fourth = batch.run([folder], out, model=model, min_area=6, resume=True)
    assert fourth.resumed == 0 and fourth.frames == 7


KILLER = """
import os, signal, sys
from pathlib import Path

write_bytes = Path.write_bytes

def dying_write(self, data):
    # Half of b/x.jpg's second PNG reaches the disk, then the process is killed.
    if self.name.startswith(".x_filtered.") and self.parent.name == "x.jpg":
        with open(self, "wb") as file:
            file.write(data[: len(data) // 2])
        os.kill(os.getpid(), signal.SIGKILL)
    return write_bytes(self, data)

Path.write_bytes = dying_write
from branchfilter.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_a_kill_in_the_middle_of_a_write_loses_only_the_item_in_flight(
    tmp_path: Path, model: Path
) -> None:
    folder = make_inputs(tmp_path)
    out = tmp_path / "out"
    args = ["batch", str(folder), "-o", str(out), "--model", str(model), "--threads-per-worker"]
    killed = subprocess.run(
        [sys.executable, "-c", KILLER, *args, "1", *OPTIONS],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert killed.returncode == -9, killed.stderr
    half = list((out / "b" / "x.jpg").glob(".x_filtered.*.partial.png"))
    assert len(half) == 1 and not (out / "b" / "x.jpg" / "x_filtered.png").exists()
    done = sorted(p.relative_to(out / ".batch").as_posix() for p in out.rglob(".batch/**/*.json"))
    assert done == ["a/clip.avi.json", "a/x.png.json"]
    stamps = {path: path.stat().st_mtime_ns for path in out.rglob(".batch/**/*.json")}

    resumed = batch.run([folder], out, model=model, min_area=5, resume=True)
    assert resumed.resumed == 2 and resumed.frames == 2  # b/x.jpg and b/x.png, nothing more
    assert all(path.stat().st_mtime_ns == stamp for path, stamp in stamps.items())
    assert not list(out.rglob(".*.partial.*"))
    clean = tmp_path / "clean"
    uninterrupted = batch.run([folder], clean, model=model, min_area=5)
    assert outputs(out) == outputs(clean)
    assert steady(resumed.rows) == [
        {**row, "resumed": row["item"] in ("a/clip.avi", "a/x.png")}
        for row in steady(uninterrupted.rows)
    ]


def test_each_item_starts_with_a_reset_pipeline(
    tmp_path: Path, model: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = make_inputs(tmp_path)
    events: list[str] = []
    call = Pipeline.__call__

    def counted(self: Pipeline, image: Any) -> Any:
        events.append("frame")
        return call(self, image)

    monkeypatch.setattr(Pipeline, "reset", lambda self: events.append("reset"), raising=False)
    monkeypatch.setattr(Pipeline, "__call__", counted)
    batch.run([folder / "a"], tmp_path / "out", model=model)
    assert events == ["reset", *["frame"] * 4, "reset", "frame"]


def test_bad_options_are_errors_before_any_work(
    tmp_path: Path, model: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = make_inputs(tmp_path)
    out = tmp_path / "out"
    cases = {
        "workers and address are for engine='ray' only": [str(folder), "--workers", "2"],
        "no such file or folder": [str(tmp_path / "nothing"), str(folder)],
        "min_area": [str(folder), "--min-area", "-1"],
        "is not an ONNX model": [str(folder), "--model", str(folder / "b" / "bad.png")],
        "input_scale must be in 0.25..4": [str(folder), "--input-scale", "8"],
        "must not repeat a factor": [str(folder), "--input-scale", "2,2"],
    }
    for message, args in cases.items():
        assert main(["batch", *args, "-o", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("branchfilter: error: "), err
        assert message in err[0]
    assert not out.exists()
    with pytest.raises(TypeError, match="not both"):
        batch.run([folder], out, options=PipelineOptions(), min_area=5)
    with pytest.raises(ValueError, match="engine must be one of local, ray"):
        batch.run([folder], out, engine="dask")
    with pytest.raises(ValueError, match="provider must be one of auto, tensorrt, cuda, cpu"):
        batch.run([folder], out, engine="ray", provider="gpu")
    with pytest.raises(TypeError, match="unknown"):
        batch.run([folder], out, min_aera=5)
    with pytest.raises(TypeError, match="input_scale must be a number"):
        PipelineOptions(input_scale="1")  # type: ignore[arg-type]
    # The input scale decides the masks, so a run at another one redoes every item.
    prints = {
        PipelineOptions(model=model, input_scale=scale).fingerprint()
        for scale in (1.5, 1.0, [1.0, 1.5])
    }
    assert len(prints) == 3
    assert PipelineOptions(input_scale=[1.25, 2]).input_scale == (1.25, 2.0)
    # So does the mirror, which reaches every worker's pipeline.
    mirrored = PipelineOptions(model=model, mirror=True)
    assert mirrored.fingerprint() != PipelineOptions(model=model).fingerprint()
    assert mirrored.pipeline(threads=1).mirror
    with pytest.raises(TypeError, match="mirror must be a bool"):
        PipelineOptions(mirror=1)  # type: ignore[arg-type]


def test_without_ray_the_error_names_the_extra(
    tmp_path: Path, model: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray: ImportError
    folder = make_inputs(tmp_path)
    with pytest.raises(ImportError, match=r"pip install 'branchfilter\[ray\]'"):
        batch.run([folder], tmp_path / "out", engine="ray", model=model)
    assert main(["batch", str(folder), "-o", str(tmp_path / "o"), "--engine", "ray"]) == 2
    assert "branchfilter[ray]" in capsys.readouterr().err


class FakeRay:
    """What _ray_session calls of ``ray``, recorded."""

    def __init__(self) -> None:
        self.calls: list[dict[str, Any]] = []

    def is_initialized(self) -> bool:
        return bool(self.calls)

    def init(self, **kwargs: Any) -> None:
        self.calls.append(kwargs)

    def cluster_resources(self) -> dict[str, float]:
        return {"CPU": float(self.calls[-1].get("num_cpus", 8))}


@pytest.mark.parametrize(
    ("workers", "threads", "expected"),
    [(None, None, (2, 1)), (1, None, (1, 2)), (None, 2, (1, 2)), (2, 1, (2, 1))],
)
def test_a_local_ray_fits_the_cores_on_127_0_0_1_without_usage_stats(
    monkeypatch: pytest.MonkeyPatch,
    workers: int | None,
    threads: int | None,
    expected: tuple[int, int],
) -> None:
    fake = FakeRay()
    monkeypatch.setattr(batch, "_import_ray", lambda: fake)
    monkeypatch.setattr(batch, "default_threads", lambda: 2)
    monkeypatch.delenv("RAY_USAGE_STATS_ENABLED", raising=False)
    _, _, started, *chosen = batch._ray_session(None, workers, threads)
    assert started and tuple(chosen) == expected
    (call,) = fake.calls
    assert call["address"] == "local" and call["_node_ip_address"] == "127.0.0.1"
    assert call["num_cpus"] == expected[0] * expected[1] and not call["include_dashboard"]
    assert os.environ["RAY_USAGE_STATS_ENABLED"] == "0"


def test_more_threads_than_cores_or_a_cluster_address(monkeypatch: pytest.MonkeyPatch) -> None:
    fake = FakeRay()
    monkeypatch.setattr(batch, "_import_ray", lambda: fake)
    monkeypatch.setattr(batch, "default_threads", lambda: 2)
    with pytest.raises(ValueError, match="2 workers x 2 threads need 4 cores; this machine has 2"):
        batch._ray_session(None, 2, 2)
    assert fake.calls == []
    # On a cluster, Ray's CPU accounting places the workers; the default fills its CPUs.
    _, _, started, workers, threads = batch._ray_session("ray://head:10001", None, 2)
    assert fake.calls[0]["address"] == "ray://head:10001"
    assert started and (workers, threads) == (4, 2)


@pytest.mark.timeout(300)
def test_the_ray_engine_writes_what_the_local_engine_writes(tmp_path: Path, model: Path) -> None:
    folder = make_inputs(tmp_path)
    local = tmp_path / "local"
    expected = batch.run([folder], local, model=model, min_area=5, threads_per_worker=1)
    out = tmp_path / "ray"
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    done = subprocess.run(
        [
            *(sys.executable, "-m", "branchfilter", "batch", str(folder), "-o", str(out)),
            *("--engine", "ray", "--workers", "2", "--threads-per-worker", "1"),
            *("--batch-size", "1", "--model", str(model), *OPTIONS),
        ],
        capture_output=True,
        text=True,
        timeout=280,
        env=env,
    )
    assert done.returncode == 2, done.stderr  # the corrupt file, as locally
    assert "5 items: 5 run (7 frames), 0 resumed, 1 failed" in done.stdout
    assert "with 2 x 1 threads (ray engine" in done.stdout and "Ray started in" in done.stdout
    assert outputs(out) == outputs(local)
    rows = pq.read_table(out / "summary.parquet").to_pylist()
    assert steady(rows) == steady(expected.rows)
    assert len({row["worker"] for row in rows}) <= 2
    ray_record = json.loads((out / "a" / "x.png" / "x.json").read_text())
    assert ray_record["threads"] == 1
    assert "Traceback" not in done.stderr
