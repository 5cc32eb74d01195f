"""The benchmark: JSON fields of `trustnav bench planner --json` and the fast-sampling quality table."""

import json
import math
import sys

import typer
from typer.testing import CliRunner

from trustnav_planner.bench import fast_sampling_quality, run_bench
from trustnav_planner.checkpoint import save_checkpoint
from trustnav_planner.cli import bench
from trustnav_planner.model import DenoiserConfig
from trustnav_planner.train import TrainConfig, train

from .helpers import tiny_checkpoint


def test_bench_json_has_exactly_the_product_fields(tmp_path) -> None:
    c = tiny_checkpoint()
    save_checkpoint(tmp_path / "ckpt", c.model, c.normalizer, c.schedule, {"model_id": "tiny"})
    app = typer.Typer()
    app.command()(bench)
    result = CliRunner().invoke(
        app,
        [
            "--checkpoint",
            str(tmp_path / "ckpt"),
            "--k",
            "3",
            "--steps",
            "3",
            "--fast-steps",
            "2",
            "--repeats",
            "2",
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert set(report) == {"plan_ms", "k", "steps", "peak_rss_mb"}
    assert set(report["plan_ms"]) == {"default", "fast"}
    assert all(
        set(v) == {"p50", "p95"} and v["p95"] >= v["p50"] > 0 for v in report["plan_ms"].values()
    )
    assert (
        report["k"] == 3
        and report["steps"] == {"default": 3, "fast": 2}
        and report["peak_rss_mb"] > 0
    )


def test_run_bench_default_model_plans() -> None:
    result = run_bench(k=2, steps=2, fast_steps=1, repeats=2, warmup=1)
    assert len(result.default_ms) == len(result.fast_ms) == 2
    assert result.parameters > 100_000


def test_fast_sampling_quality_on_a_dataset(tiny_dataset, tmp_path) -> None:
    config = TrainConfig(
        steps=3,
        batch_size=8,
        val_every=3,
        checkpoint_every=3,
        denoiser=DenoiserConfig(
            down_dims=(16, 32), n_groups=4, time_embed_dim=16, cond_embed_dim=16, attention_heads=2
        ),
    )
    train(config, tiny_dataset, tmp_path / "ckpt", progress=False)
    table = fast_sampling_quality(
        tmp_path / "ckpt", tiny_dataset, split="val", n_samples=2, k=2, steps=2, fast_steps=1
    )
    assert set(table) == {"default", "fast-cold", "fast-warm"}
    for row in table.values():
        assert 0.0 <= row["violation"] <= 1.0
        assert all(math.isfinite(v) for v in row.values())


def test_quality_data_without_the_simulator_names_the_harness(tmp_path, monkeypatch) -> None:
    """The planner installed for flight has no trustnav_sim: --quality-data says what to install,
    before any latency run."""
    for name in ("trustnav_sim", "trustnav_sim.scene", "trustnav_sim.truth"):
        monkeypatch.setitem(sys.modules, name, None)  # `import` raises ImportError
    c = tiny_checkpoint()
    save_checkpoint(tmp_path / "ckpt", c.model, c.normalizer, c.schedule, {"model_id": "tiny"})
    app = typer.Typer()
    app.command()(bench)
    args = ["--checkpoint", str(tmp_path / "ckpt"), "--quality-data", str(tmp_path), "--json"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2
    assert "trustnav_sim" in result.output and "evaluation" in result.output
    assert "plan_ms" not in result.stdout
