"""Metrics on hand-made maps, and `eval reliability` end to end on a real dataset directory."""

import json

import numpy as np
import pytest
import torch
import typer
from typer.testing import CliRunner

from trustnav_reliability import cli
from trustnav_reliability.checkpoint import save_student
from trustnav_reliability.metrics import ReliabilityMetrics, material_classes
from trustnav_reliability.model import ReliabilityStudent

NAMES = {0: "none", 1: "diffuse", 2: "glass", 3: "mirror", 4: "glossy", 5: "emitter"}


def test_metrics_on_a_hand_made_case() -> None:
    # 1 x 5 image: glass, glass, diffuse, diffuse, emitter.
    material = np.array([[2, 2, 1, 1, 5]], np.uint8)
    rgb = np.zeros((1, 5, 3), np.uint8)
    teacher = np.array([[0.0, 0.0, 1.0, 1.0, 0.0]], np.float32)
    student = np.array([[0.2, 0.9, 0.5, 1.0, 0.1]], np.float32)
    m = ReliabilityMetrics(NAMES)
    m.update(student, teacher, material, rgb)
    r = m.result()
    assert r["mae"] == pytest.approx((0.2 + 0.9 + 0.5 + 0.0 + 0.1) / 5)
    # tau_h: student {0, 4}, teacher {0, 1, 4} -> 2/3; tau_s: student {0, 2, 4} -> 2/4.
    assert r["iou_tau_h"] == pytest.approx(2 / 3)
    assert r["iou_tau_s"] == pytest.approx(2 / 4)
    assert r["recall"] == {"glass": 0.5, "mirror": None, "glossy": None, "glare": 1.0}
    assert r["false_alarm_diffuse"] == pytest.approx(0.5)
    # ECE bins: 0.2->b2 (t 0), 0.9->b9 (t 0), 0.5->b5 (t 1), 1.0->b9 (t 1), 0.1->b1 (t 0).
    expected_ece = (0.2 + abs(1.9 - 1.0) + 0.5 + 0.1) / 5
    assert r["ece"] == pytest.approx(expected_ece)
    assert r["n_pixels"] == 5
    # Accumulating twice, or merging a copy, changes no ratio.
    m.merge(m.state.copy())
    assert m.result()["mae"] == pytest.approx(r["mae"]) and m.result()["n_pixels"] == 10


def test_glare_includes_saturated_pixels_and_leaves_diffuse() -> None:
    material = np.array([[1, 1, 4, 5]], np.uint8)
    rgb = np.array([[[255, 40, 40], [249, 249, 249], [255, 255, 255], [0, 0, 0]]], np.uint8)
    classes = material_classes(material, rgb, NAMES)
    np.testing.assert_array_equal(classes["glare"], [[True, False, True, True]])
    np.testing.assert_array_equal(classes["diffuse"], [[False, True, False, False]])
    np.testing.assert_array_equal(classes["glossy"], [[False, False, True, False]])


def _app() -> typer.Typer:
    app = typer.Typer()
    app.command("eval")(cli.evaluate)
    app.command("other")(cli.bench)  # two commands, so typer keeps "eval" as a subcommand
    return app


def test_eval_cli_json_and_overlays(tiny_dataset, tmp_path, tiny_config) -> None:
    torch.manual_seed(0)
    ckpt = tmp_path / "ckpt"
    save_student(ckpt, ReliabilityStudent(tiny_config).eval(), {"note": "untrained"})
    out = tmp_path / "overlays"
    result = CliRunner().invoke(
        _app(),
        [
            "eval",
            "--data",
            str(tiny_dataset),
            "--ckpt",
            str(ckpt),
            "--split",
            "val",
            "--json",
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    metrics = json.loads(result.stdout.strip().splitlines()[-1])
    assert set(metrics) == {
        "mae",
        "iou_tau_h",
        "iou_tau_s",
        "recall",
        "false_alarm_diffuse",
        "ece",
        "n_pixels",
    }
    assert set(metrics["recall"]) == {"glass", "mirror", "glossy", "glare"}
    assert metrics["n_pixels"] == 4 * 72 * 108  # native resolution, not the network's
    pngs = sorted(out.glob("*.png"))
    assert len(pngs) == 4
    import cv2

    assert cv2.imread(str(pngs[0])).shape == (72, 3 * 108, 3)


def test_eval_cli_names_an_empty_split(tiny_dataset, tmp_path, tiny_config) -> None:
    ckpt = tmp_path / "ckpt"
    save_student(ckpt, ReliabilityStudent(tiny_config).eval(), {})
    result = CliRunner().invoke(
        _app(), ["eval", "--data", str(tiny_dataset), "--ckpt", str(ckpt), "--json"]
    )
    assert result.exit_code == 2
