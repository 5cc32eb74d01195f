"""Dataset generation and the reader: format, determinism, resume, split by scene, corrupted
shards reported and skipped, torch wrapper, and the CLI (generate, info, preview, bench)."""

import json
import logging
import pickle
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from trustnav_schemas.dataset import (
    SAMPLE_FIELDS,
    DatasetError,
    expected_shape,
    open_dataset,
    read_manifest,
)
from trustnav_sim.cli_dataset import bench_dataset, dataset_app
from trustnav_sim.dataset import DatasetConfig, generate_dataset, scene_split, shard_file
from trustnav_sim.scene import generate_scene, load_scene, save_scene
from trustnav_sim.truth import TrueDistanceField

TINY = {"seed": 11, "scenes": 2, "samples_per_scene": 2, "width": 64, "height": 48}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("ds") / "tiny"
    generate_dataset(directory, DatasetConfig(**TINY))
    return directory


def _copy(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(src, dst)
    return dst


def test_samples_follow_the_format_and_the_expert_is_safe(tiny):
    dataset = open_dataset(tiny)
    manifest = dataset.manifest
    assert len(dataset) == 4 and not dataset.skipped
    assert manifest.resolution == (64, 48) and manifest.horizon == 32 and manifest.dt_s == 0.1
    assert manifest.raw["counts"]["samples"] == 4 and manifest.raw["seed"] == 11
    assert manifest.raw["code_version"]
    radius = manifest.raw["config"]["expert"]["radius_m"]
    for sample in dataset:
        for name, (dtype, _) in SAMPLE_FIELDS.items():
            value = np.asarray(getattr(sample, name))
            assert value.shape == expected_shape(name, (64, 48), 32), name
            if name != "scene_id":
                assert value.dtype == dtype, name
        # Ego frame: waypoint 0 at the vehicle, goal 2-6 m away and in front (in view).
        assert np.allclose(sample.trajectory[0], 0.0, atol=1e-6)
        assert 2.0 - 1e-4 <= np.linalg.norm(sample.goal) <= 6.0 + 1e-4
        assert sample.goal[0] > 0
        assert np.all((sample.teacher >= 0) & (sample.teacher <= 1))
        # The camera sits at the start pose and looks along the ego x axis.
        assert np.allclose(sample.T_world_camera[:3, 3], sample.start_position)
        assert np.allclose(sample.T_world_camera[:3, 2], sample.T_world_ego[:3, 0])
        # ... and is the same camera as bus messages carry it.
        camera, camera_pose = sample.camera_geometry()
        assert (camera.width, camera.height) == (64, 48)
        assert np.allclose((camera.fx, camera.fy, camera.cx, camera.cy), sample.intrinsics)
        assert np.allclose(camera_pose.matrix(), sample.T_world_camera)
        # The expert trajectory keeps the vehicle radius from the TRUE geometry (glass solid).
        scene = load_scene(dataset.scene_file(sample.scene_id))
        truth = TrueDistanceField(scene, cell_m=1e3)  # one group: exact, independent of grouping
        assert truth.distance(sample.to_world(sample.trajectory)).min() >= radius
        # The start velocity is where the trajectory starts heading.
        first_step = (sample.trajectory[1] - sample.trajectory[0]) / 0.1
        assert np.linalg.norm(first_step - sample.v0) < 0.5


def test_same_seed_gives_the_same_data(tiny, tmp_path):
    again = tmp_path / "again"
    generate_dataset(again, DatasetConfig(**TINY))
    first, second = read_manifest(tiny), read_manifest(again)
    assert [s.sha256 for s in first.shards] == [s.sha256 for s in second.shards]
    other = tmp_path / "other"
    generate_dataset(other, DatasetConfig(**{**TINY, "seed": 12, "scenes": 1}))
    assert read_manifest(other).shards[0].sha256 != first.shards[0].sha256


def test_interrupted_run_resumes_and_keeps_finished_shards(tiny, tmp_path):
    directory = _copy(tiny, tmp_path)
    kept = directory / shard_file(0)
    kept_mtime = kept.stat().st_mtime_ns
    # Interrupted mid-shard: shard 1's data was written but not its record; and a stray temp file.
    (directory / "shards" / "shard-000001.json").unlink()
    (directory / "shards" / "shard-000001.npz.tmp").write_bytes(b"partial")
    manifest = generate_dataset(directory, DatasetConfig(**TINY))
    assert kept.stat().st_mtime_ns == kept_mtime
    assert [s["sha256"] for s in manifest["shards"]] == [
        s.sha256 for s in read_manifest(tiny).shards
    ]
    # A run with different content settings refuses the directory instead of mixing data.
    with pytest.raises(DatasetError, match="different config"):
        generate_dataset(directory, DatasetConfig(**{**TINY, "samples_per_scene": 3}))


def test_corrupted_shard_is_reported_and_skipped(tiny, tmp_path, caplog):
    directory = _copy(tiny, tmp_path)
    path = directory / shard_file(1)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte inside an image array
    path.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING, logger="trustnav_schemas.dataset"):
        dataset = open_dataset(directory)
    assert len(dataset) == 2
    assert [s.file for s in dataset.skipped] == [shard_file(1)]
    assert "sha256" in dataset.skipped[0].reason
    assert shard_file(1) in caplog.text and "sha256" in caplog.text
    assert {dataset[i].scene_id for i in range(len(dataset))} == {
        read_manifest(tiny).shards[0].scene_id
    }
    # A truncated shard is caught even by the fast check; the CLI lists it and exits 1.
    path.write_bytes(bytes(data[: len(data) // 3]))
    fast = open_dataset(directory, verify="fast")
    assert len(fast) == 2 and "size" in fast.skipped[0].reason
    result = CliRunner().invoke(_app(), ["dataset", "info", str(directory), "--json"])
    assert result.exit_code == 1
    report = json.loads(result.stdout)
    assert report["samples"] == 2 and report["skipped_shards"][0]["file"] == shard_file(1)
    # Resuming generation replaces the corrupted shard with the same data it should have held.
    manifest = generate_dataset(directory, DatasetConfig(**TINY))
    assert [s["sha256"] for s in manifest["shards"]] == [
        s.sha256 for s in read_manifest(tiny).shards
    ]
    assert len(open_dataset(directory)) == 4


def test_manifest_errors_name_the_file_and_field(tiny, tmp_path):
    directory = _copy(tiny, tmp_path)
    manifest = json.loads((directory / "manifest.json").read_text())
    del manifest["horizon"]
    (directory / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match=r"manifest\.json: missing field 'horizon'"):
        open_dataset(directory)
    manifest["horizon"] = 32
    manifest["shards"][0]["split"] = "holdout"
    (directory / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match=r"shards\[0\]\.split"):
        open_dataset(directory)
    with pytest.raises(DatasetError, match="missing"):
        open_dataset(tmp_path)


def test_split_is_by_scene(tiny):
    splits = [scene_split(i, (0.8, 0.1, 0.1)) for i in range(400)]
    for block in range(0, 400, 20):  # exact shares in every block of 20 consecutive scenes
        chunk = splits[block : block + 20]
        assert (chunk.count("train"), chunk.count("val"), chunk.count("test")) == (16, 2, 2)
    assert splits[:3] == ["train"] * 3  # a small dataset still has training scenes
    assert set(splits[:10]) == {"train", "val", "test"}
    assert {scene_split(i, (0.0, 0.0, 1.0)) for i in range(40)} == {"test"}
    manifest = read_manifest(tiny).raw
    scene_sets = [set(manifest["splits"][s]) for s in ("train", "val", "test")]
    assert sum(len(s) for s in scene_sets) == len(set().union(*scene_sets)) == 2
    for split, scenes in zip(("train", "val", "test"), scene_sets, strict=True):
        dataset = open_dataset(tiny, split)
        assert {sample.scene_id for sample in dataset} == scenes


def test_torch_dataset_batches(tiny):
    import torch
    from torch.utils.data import DataLoader

    view = open_dataset(tiny).torch()
    batch = next(iter(DataLoader(view, batch_size=2)))
    assert batch["rgb"].shape == (2, 48, 64, 3) and batch["rgb"].dtype == torch.uint8
    assert batch["trajectory"].shape == (2, 32, 3) and len(batch["scene_id"]) == 2
    # DataLoader workers started by spawn receive a pickled copy with its own shard handle.
    copy = pickle.loads(pickle.dumps(view))
    assert torch.equal(copy[3]["depth_true"].nan_to_num(), view[3]["depth_true"].nan_to_num())


def test_scene_files_are_used_and_saved_beside_the_samples(tmp_path):
    scenes = tmp_path / "hand"
    scenes.mkdir()
    save_scene(generate_scene(5), scenes / "my warehouse.json")
    out = tmp_path / "from_files"
    config = DatasetConfig(**{**TINY, "scenes": 1, "samples_per_scene": 1})
    manifest = generate_dataset(out, config, scene_files=scenes)
    scene_id = manifest["shards"][0]["scene_id"]
    assert scene_id == "file-000000-my_warehouse"
    assert load_scene(out / "scenes" / f"{scene_id}.json") == load_scene(
        scenes / "my warehouse.json"
    )
    with pytest.raises(DatasetError, match="holds 1 scene files"):
        generate_dataset(
            tmp_path / "too_many", DatasetConfig(**{**TINY, "scenes": 2}), scene_files=scenes
        )


def _app() -> typer.Typer:
    app = typer.Typer()
    app.add_typer(dataset_app, name="dataset")
    bench = typer.Typer()
    bench.command("dataset")(bench_dataset)
    app.add_typer(bench, name="bench")
    return app


def test_cli_split_makes_a_held_out_test_set_and_rejects_bad_shares(tmp_path):
    out = tmp_path / "held_out"
    args = ["dataset", "generate", "--out", str(out), "--scenes", "2", "--samples-per-scene", "1"]
    args += ["--seed", "4", "--width", "48", "--height", "32", "--json"]
    result = CliRunner().invoke(_app(), [*args, "--split", "0,0,1"])
    assert result.exit_code == 0, result.output
    per_split = json.loads(result.stdout.strip().splitlines()[-1])["per_split"]
    assert per_split["test"]["scenes"] == 2 and per_split["train"]["scenes"] == 0
    for bad in ("0.5,0.5", "a,b,c", "0.5,0.6,0.1"):
        result = CliRunner().invoke(_app(), [*args, "--out", str(tmp_path / "bad"), "--split", bad])
        assert result.exit_code != 0 and "split" in result.output.lower()


def test_cli_generate_with_workers_then_preview(tmp_path):
    out = tmp_path / "cli"
    args = ["dataset", "generate", "--out", str(out), "--scenes", "2", "--samples-per-scene", "1"]
    args += ["--seed", "4", "--workers", "2", "--width", "48", "--height", "32", "--json"]
    result = CliRunner().invoke(_app(), args)
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout.strip().splitlines()[-1])["samples"] == 2
    # Worker processes make exactly the data one process makes.
    inline = generate_dataset(
        tmp_path / "inline",
        DatasetConfig(seed=4, scenes=2, samples_per_scene=1, width=48, height=32),
    )
    assert [s.sha256 for s in read_manifest(out).shards] == [s["sha256"] for s in inline["shards"]]
    sheet = tmp_path / "sheet.png"
    result = CliRunner().invoke(_app(), ["dataset", "preview", str(out), "--out", str(sheet)])
    assert result.exit_code == 0, result.output
    assert sheet.stat().st_size > 10_000 and sheet.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench_prints_one_json_object():
    args = ["bench", "dataset", "--json", "--workers", "1", "--width", "48", "--height", "32"]
    args += ["--scenes", "1", "--samples-per-scene", "1"]
    result = CliRunner().invoke(_app(), args)
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert set(report) == {"samples_per_s", "workers", "resolution"}
    assert (
        report["samples_per_s"] > 0 and report["workers"] == 1 and report["resolution"] == "48x32"
    )


def test_killed_generate_process_resumes_to_the_same_data(tmp_path):
    out = tmp_path / "killed"
    args = [
        "--scenes",
        "3",
        "--samples-per-scene",
        "1",
        "--seed",
        "21",
        "--width",
        "48",
        "--height",
        "32",
    ]
    command = [
        sys.executable,
        "-c",
        "from trustnav_sim.cli_dataset import dataset_app; dataset_app()",
    ]
    process = subprocess.Popen(
        [*command, "generate", "--out", str(out), *args], stderr=subprocess.DEVNULL
    )
    try:
        deadline = time.monotonic() + 60
        while not (out / "shards" / "shard-000000.json").exists():
            assert process.poll() is None, "generate exited before it could be interrupted"
            assert time.monotonic() < deadline
            time.sleep(0.05)
    finally:
        process.kill()
        process.wait()
    finished = sorted(p.name for p in (out / "shards").glob("*.json"))
    assert "shard-000002.json" not in finished  # it was really interrupted
    kept_mtime = (out / shard_file(0)).stat().st_mtime_ns
    result = CliRunner().invoke(_app(), ["dataset", "generate", "--out", str(out), *args, "--json"])
    assert result.exit_code == 0, result.output
    assert (out / shard_file(0)).stat().st_mtime_ns == kept_mtime
    fresh = tmp_path / "fresh"
    generate_dataset(
        fresh, DatasetConfig(seed=21, scenes=3, samples_per_scene=1, width=48, height=32)
    )
    assert [s.sha256 for s in read_manifest(out).shards] == [
        s.sha256 for s in read_manifest(fresh).shards
    ]
    assert len(open_dataset(out)) == 3


def test_cluster_jobs_split_the_scene_range_into_one_dataset(tiny, tmp_path):
    shared = tmp_path / "shared"
    generate_dataset(shared, DatasetConfig(**{**TINY, "scene_start": 1, "scenes": 1}))
    manifest = generate_dataset(shared, DatasetConfig(**{**TINY, "scene_start": 0, "scenes": 1}))
    # Each job's manifest lists every finished shard in the directory, whichever job made it.
    assert [s["scene_index"] for s in manifest["shards"]] == [0, 1]
    assert [s["sha256"] for s in manifest["shards"]] == [
        s.sha256 for s in read_manifest(tiny).shards
    ]


def test_merge_links_the_sources_into_one_verified_dataset(tiny, tmp_path):
    other = tmp_path / "other"
    generate_dataset(other, DatasetConfig(**{**TINY, "seed": 12, "scenes": 1}))
    merged = tmp_path / "merged"
    result = CliRunner().invoke(
        dataset_app, ["merge", "--out", str(merged), str(tiny), str(other), "--json"]
    )
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["samples"] == 6
    dataset = open_dataset(merged)  # full verification: sha256 and arrays of the linked shards
    assert len(dataset) == 6 and not dataset.skipped
    sources = [open_dataset(tiny), open_dataset(other)]
    expected = [s for source in sources for s in source]
    for got, want in zip(dataset, expected, strict=True):
        assert got.scene_id == want.scene_id
        assert np.array_equal(got.trajectory, want.trajectory)
        assert load_scene(dataset.scene_file(got.scene_id)) is not None
    split_of = {r.scene_id: r.split for m in map(read_manifest, (tiny, other)) for r in m.shards}
    assert {r.scene_id: r.split for r in dataset.manifest.shards} == split_of
    # The merged directory is not a generation run: resuming one into it is refused.
    with pytest.raises(DatasetError, match="different config"):
        generate_dataset(merged, DatasetConfig(**TINY))


def test_merge_refuses_what_does_not_fit(tiny, tmp_path):
    def merge(out: Path, *sources: Path):
        return CliRunner().invoke(dataset_app, ["merge", "--out", str(out), *map(str, sources)])

    twice = merge(tmp_path / "twice", tiny, tiny)
    assert twice.exit_code == 2 and "is in both" in twice.output
    wide = tmp_path / "wide"
    generate_dataset(wide, DatasetConfig(**{**TINY, "seed": 13, "scenes": 1, "width": 80}))
    sizes = merge(tmp_path / "sizes", tiny, wide)
    assert sizes.exit_code == 2 and "resolution" in sizes.output
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "notes.txt").write_text("mine")
    refused = merge(taken, tiny, wide)
    assert refused.exit_code == 2 and "not an empty directory" in refused.output
    assert sorted(p.name for p in taken.iterdir()) == ["notes.txt"]
    missing = merge(tmp_path / "missing", tiny, tmp_path / "nowhere")
    assert missing.exit_code == 2 and "nowhere" in missing.output
