"""The offline evaluation: metric functions on hand-made trajectories in a hand-made scene, the
checkpoint checks, and one end-to-end `eval planner` run on a tiny dataset with tiny random models
(the planner tests' samples and tiny denoiser, from tests/planner)."""

import csv
import json
import math

import numpy as np
import pytest
import typer
from planner.conftest import (
    HEIGHT,
    HORIZON,
    R_EGO_CAMERA,
    WIDTH,
    make_sample,
    write_planner_dataset,
)
from planner.helpers import tiny_denoiser_config
from typer.testing import CliRunner

from trustnav_eval.offline_cli import planner as evaluate
from trustnav_eval.planner_eval import (
    METHODS,
    METRICS,
    VARIANTS,
    EvaluationError,
    evaluate_trajectory,
    load_variants,
    path_metrics,
    project_reliability,
    summarize,
)
from trustnav_planner.checkpoint import PlannerCheckpoint, save_checkpoint
from trustnav_planner.model import ConditionalUnet1D
from trustnav_planner.representation import Normalizer
from trustnav_planner.sampler import NoiseScheduleConfig
from trustnav_sim.scene import Box, Light, Scene
from trustnav_sim.truth import TrueDistanceField

# A 10 x 10 x 4 m room with a glass pane across x = 3 (0.2 m thick, y in [-1, 1], z in [0, 3]).
ROOM = Scene(
    name="hand-made",
    bounds=((-5.0, -5.0, 0.0), (5.0, 5.0, 4.0)),
    boxes=[Box(center=(3.0, 0.0, 1.5), size=(0.2, 2.0, 3.0), material="glass")],
    lights=[Light(position=(0.0, 0.0, 3.5), intensity=1.0)],
)


def line(a, b, n=11) -> np.ndarray:
    return np.linspace(np.asarray(a, float), np.asarray(b, float), n)


def test_straight_clear_path() -> None:
    truth = TrueDistanceField(ROOM)
    p = line((0, -3, 1.5), (2, -3, 1.5))  # parallel to the pane, 2 m to its side
    m = path_metrics(p, np.array([2.5, -3, 1.5]), truth.distance(p))
    assert m["length_m"] == pytest.approx(2.0)
    assert m["path_efficiency"] == pytest.approx(1.0)
    assert m["goal_distance_m"] == pytest.approx(0.5)
    # nearest solid: the wall at y = -5, 2 m away (the pane's corner (2.9, -1) is farther)
    assert m["min_distance_m"] == pytest.approx(1.5, abs=1e-5)  # the floor is 1.5 m below
    assert m["clearance_m"] == pytest.approx(1.5, abs=1e-5)
    assert m["violation"] == 0.0


def test_path_through_glass_counts_violations() -> None:
    truth = TrueDistanceField(ROOM)
    p = line((2.0, 0.0, 1.5), (4.0, 0.0, 1.5), n=21)  # every 0.1 m straight through the pane
    m = path_metrics(p, p[-1], truth.distance(p))
    # waypoints with |x - 3| < 0.1 + 0.2 (half thickness + radius): x = 2.8 .. 3.2 -> 5 of 21
    assert m["violation"] == pytest.approx(5 / 21)
    assert m["min_distance_m"] == pytest.approx(-0.1, abs=1e-5)  # centre of the 0.2 m pane
    assert m["goal_distance_m"] == 0.0


def test_detour_efficiency_and_stationary_path() -> None:
    d = np.ones(21)
    detour = np.concatenate([line((0, 0, 1), (1, 0, 1)), line((1, 0, 1), (1, 1, 1))[1:]])
    m = path_metrics(detour, detour[-1], d[: len(detour)])
    assert m["length_m"] == pytest.approx(2.0)
    assert m["path_efficiency"] == pytest.approx(math.sqrt(2) / 2)
    still = np.zeros((5, 3))
    assert math.isnan(path_metrics(still, np.ones(3), np.ones(5))["path_efficiency"])
    with pytest.raises(ValueError, match="true_distance"):
        path_metrics(still, np.ones(3), np.ones(4))


def camera_at_origin() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A camera at (0, 0, 1.5) looking along +x; teacher map: left half 0.2, right half 1.0."""
    T = np.eye(4)
    T[:3, :3] = R_EGO_CAMERA
    T[:3, 3] = (0.0, 0.0, 1.5)
    teacher = np.ones((HEIGHT, WIDTH))
    teacher[:, : WIDTH // 2] = 0.2
    return T, teacher, np.array([20.0, 20.0, WIDTH / 2 - 0.5, HEIGHT / 2 - 0.5])


def test_reliability_projection() -> None:
    T, teacher, k = camera_at_origin()
    # ahead and to the right (-y is right), ahead and to the left, behind, far outside the view
    points = np.array([[3.0, -0.5, 1.5], [3.0, 0.5, 1.5], [-2.0, 0.0, 1.5], [1.0, 5.0, 1.5]])
    tau = project_reliability(points, teacher, k, T)
    assert tau[0] == pytest.approx(1.0)
    assert tau[1] == pytest.approx(0.2)
    assert np.isnan(tau[2:]).all()
    truth = TrueDistanceField(ROOM)
    right = line((0.5, -0.3, 1.5), (2.0, -0.3, 1.5))
    m = evaluate_trajectory(right, right[-1], truth.distance, teacher, k, T)
    assert m["mean_reliability"] == pytest.approx(1.0)
    assert set(m) == set(METRICS)
    behind = line((-0.5, 0, 1.5), (-2.0, 0, 1.5))
    assert math.isnan(
        evaluate_trajectory(behind, behind[-1], truth.distance, teacher, k, T)["mean_reliability"]
    )


def test_summary_skips_undefined_values() -> None:
    rows = summarize(
        {
            "a": [
                {m: 1.0 for m in METRICS},
                {**{m: 3.0 for m in METRICS}, "path_efficiency": math.nan},
            ],
            "b": [{**{m: 0.0 for m in METRICS}, "mean_reliability": math.nan}],
        }
    )
    a, b = rows
    assert a["metrics"]["length_m"] == {"mean": 2.0, "std": 1.0}
    assert a["metrics"]["path_efficiency"] == {"mean": 1.0, "std": 0.0}
    assert b["metrics"]["mean_reliability"] == {"mean": None, "std": None}


# --------------------------------------------------------------------------------------------


def student_token_shapes() -> tuple[tuple[int, int], tuple[int, int]]:
    """(N_I, C_I), (N_S, C_S) of the shipped reliability student's tokens."""
    from trustnav_reliability.runtime import ReliabilityPredictor

    p = ReliabilityPredictor.load(threads=1).predict(
        np.zeros((HEIGHT, WIDTH, 3), np.uint8), np.full((HEIGHT, WIDTH), 3.0, np.float32)
    )
    return p.image_tokens.shape, p.reliability_tokens.shape


TOKENS = student_token_shapes()


def tiny_variant(representation: str, variant: str) -> PlannerCheckpoint:
    """An untrained tiny planner whose token shapes fit the shipped reliability student."""
    (n_i, c_i), (n_s, c_s) = TOKENS
    cfg = tiny_denoiser_config(
        horizon=HORIZON,
        n_image_tokens=n_i,
        image_token_dim=c_i,
        n_reliability_tokens=n_s,
        reliability_token_dim=c_s,
        use_reliability=variant == "full",
    )
    t = np.linspace(0, 1, HORIZON)[:, None]
    lines = np.stack([t * np.array([2.0, y, 0.1]) for y in (-0.5, 0.5)])
    return PlannerCheckpoint(
        ConditionalUnet1D(cfg),
        Normalizer.fit(lines, representation),
        NoiseScheduleConfig(num_train_timesteps=20),
        {"model_id": f"tiny-{representation}-{variant}", "variant": variant},
    )


@pytest.fixture(scope="module")
def tiny_checkpoints(tmp_path_factory):
    root = tmp_path_factory.mktemp("planner-ckpts")
    for name, spec in VARIANTS.items():
        c = tiny_variant(spec.representation, spec.variant)
        save_checkpoint(root / name, c.model, c.normalizer, c.schedule, c.card)
    return root


@pytest.fixture(scope="module")
def eval_dataset(tmp_path_factory):
    """Three test samples flying away from a glass pane, in the scene file of their split."""
    root = tmp_path_factory.mktemp("planner-eval-data")
    rng = np.random.default_rng(1)
    samples = [make_sample(rng, np.pi + rng.uniform(-0.3, 0.3)) for _ in range(3)]
    return write_planner_dataset(root, {"test": samples})


def test_missing_or_wrong_variant_names_the_training_command(tmp_path, tiny_checkpoints) -> None:
    with pytest.raises(EvaluationError, match="--representation delta --no-reliability"):
        load_variants(tmp_path, ["delta-no-reliability"])
    c = tiny_variant("ego", "full")
    save_checkpoint(tmp_path / "visual-only", c.model, c.normalizer, c.schedule, c.card)
    with pytest.raises(EvaluationError, match=r"not the 'visual-only' variant.*--visual-only"):
        load_variants(tmp_path, ["visual-only"])
    assert set(load_variants(tiny_checkpoints, list(VARIANTS))) == set(VARIANTS)


def test_eval_cli_end_to_end(tmp_path, eval_dataset, tiny_checkpoints) -> None:
    app = typer.Typer()
    app.command()(evaluate)
    out = tmp_path / "report"
    args = ["--data", str(eval_dataset), "--checkpoints", str(tiny_checkpoints), "--json"]
    args += ["--out", str(out), "--k", "2", "--steps", "2"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert set(report) == {"rows", "n_samples"}
    assert report["n_samples"] == 3
    assert [row["method"] for row in report["rows"]] == list(METHODS)
    for row in report["rows"]:
        assert set(row) == {"method", "metrics"}
        assert set(row["metrics"]) == set(METRICS)
        for stats in row["metrics"].values():
            assert set(stats) == {"mean", "std"}
        assert 0.0 <= row["metrics"]["violation"]["mean"] <= 1.0
    rows = {row["method"]: row["metrics"] for row in report["rows"]}
    assert rows["expert"]["violation"] == {"mean": 0.0, "std": 0.0}
    assert rows["expert"]["min_distance_m"]["mean"] > 0.2
    # the goal lies 0.5 m beyond the expert's last waypoint in every sample
    assert rows["expert"]["goal_distance_m"]["mean"] == pytest.approx(0.5, abs=1e-5)
    assert json.loads((out / "planner_eval.json").read_text()) == report
    tables = (out / "tables.md").read_text()
    assert "Table 1" in tables and "Table 2" in tables and "| classical-depth |" in tables
    assert (out / "trajectories.png").stat().st_size > 1000
    with open(out / "samples.csv") as f:
        samples = list(csv.DictReader(f))
    assert len(samples) == len(METHODS) * report["n_samples"]
    expert = [float(r["goal_distance_m"]) for r in samples if r["method"] == "expert"]
    assert np.mean(expert) == pytest.approx(rows["expert"]["goal_distance_m"]["mean"], abs=1e-6)


def test_eval_cli_reports_a_missing_variant(tmp_path, eval_dataset) -> None:
    app = typer.Typer()
    app.command()(evaluate)
    result = CliRunner().invoke(
        app, ["--data", str(eval_dataset), "--checkpoints", str(tmp_path), "--json"]
    )
    assert result.exit_code == 2
    assert "trustnav train planner" in result.output


def test_eval_refuses_tokens_of_another_student(tmp_path, eval_dataset, tiny_checkpoints) -> None:
    import shutil

    shutil.copytree(tiny_checkpoints, tmp_path / "ckpts")
    c = PlannerCheckpoint(
        ConditionalUnet1D(
            tiny_denoiser_config(
                horizon=HORIZON,
                n_image_tokens=TOKENS[0][0] + 1,
                image_token_dim=TOKENS[0][1],
            )
        ),
        tiny_variant("ego", "full").normalizer,
        NoiseScheduleConfig(num_train_timesteps=20),
        {"variant": "full"},
    )
    shutil.rmtree(tmp_path / "ckpts" / "ego")
    save_checkpoint(tmp_path / "ckpts" / "ego", c.model, c.normalizer, c.schedule, c.card)
    app = typer.Typer()
    app.command()(evaluate)
    args = ["--data", str(eval_dataset), "--checkpoints", str(tmp_path / "ckpts"), "--json"]
    result = CliRunner().invoke(app, [*args, "--k", "2", "--steps", "2"])
    assert result.exit_code == 2
    wrong = f"({TOKENS[0][0] + 1}, {TOKENS[0][1]})"
    assert "--reliability-ckpt" in result.output and wrong in result.output
