"""Contact sheet of dataset samples: RGB | stereo depth | true depth | teacher map | top-down view.

A person checks a dataset at a glance with it: where stereo lies (glass, mirrors, glare), what the
teacher distrusts, and whether the expert path from start to goal keeps clear of the scene.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from trustnav_schemas.dataset import DatasetError, DatasetSample, TrustnavDataset
from trustnav_sim.scene import Scene, load_scene

logger = logging.getLogger(__name__)

#: Top-down colours per material name.
MATERIAL_COLOURS = {
    "diffuse": "#8c8c8c",
    "glass": "#27c6ff",
    "mirror": "#b04bff",
    "glossy": "#f2d14b",
    "emitter": "#ff8a1f",
}
DEPTH_RANGE_M = (0.0, 8.0)
VIEW_MARGIN_M = 2.5


def pick_samples(n_total: int, n: int) -> list[int]:
    """Up to n indices spread evenly over n_total samples."""
    if n_total == 0:
        return []
    return sorted({int(i) for i in np.linspace(0, n_total - 1, min(n, n_total))})


def contact_sheet(dataset: TrustnavDataset, out: str | Path, samples: int = 6) -> Path:
    """Write a PNG contact sheet of ``samples`` samples spread over ``dataset``; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    indices = pick_samples(len(dataset), samples)
    if not indices:
        raise DatasetError(
            f"{dataset.directory}: no readable samples in split(s) {list(dataset.splits)}"
        )
    titles = (
        "RGB",
        "stereo depth [m]",
        "true depth [m]",
        "teacher M (red = unreliable)",
        "top-down: expert path",
    )
    fig, axes = plt.subplots(
        len(indices),
        5,
        figsize=(17, 2.9 * len(indices) + 0.8),
        squeeze=False,
        layout="constrained",
    )
    depth_cmap = matplotlib.colormaps["turbo"].with_extremes(bad="black")
    scenes: dict[str, Scene | None] = {}
    for row, index in enumerate(indices):
        sample = dataset[index]
        ax = axes[row]
        ax[0].imshow(sample.rgb)
        for col, depth in ((1, sample.depth_stereo), (2, sample.depth_true)):
            image = ax[col].imshow(
                np.ma.masked_invalid(depth),
                cmap=depth_cmap,
                vmin=DEPTH_RANGE_M[0],
                vmax=DEPTH_RANGE_M[1],
            )
        teacher = ax[3].imshow(sample.teacher, cmap="RdYlGn", vmin=0.0, vmax=1.0)
        for a in ax[:4]:
            a.set_xticks([])
            a.set_yticks([])
        valid = float(np.isfinite(sample.depth_stereo).mean())
        ax[1].set_xlabel(f"valid {valid:.0%} (black = no depth)", fontsize=8)
        ax[0].set_ylabel(f"#{index} {sample.scene_id}", fontsize=8)
        if sample.scene_id not in scenes:
            scenes[sample.scene_id] = _load(dataset, sample.scene_id)
        _top_down(ax[4], sample, scenes[sample.scene_id], sample.intrinsics)
        if row == 0:
            for a, title in zip(ax, titles, strict=True):
                a.set_title(title, fontsize=10)
    fig.colorbar(
        image, ax=axes[-1, 1:3], orientation="horizontal", fraction=0.06, label="depth [m]"
    )
    fig.colorbar(teacher, ax=axes[-1, 3], orientation="horizontal", fraction=0.06, label="M")
    fig.suptitle(
        f"{dataset.directory.name}: {len(dataset)} samples in {list(dataset.splits)}"
        + (f", {len(dataset.skipped)} corrupted shard(s) skipped" if dataset.skipped else ""),
        fontsize=12,
    )
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def _load(dataset: TrustnavDataset, scene_id: str) -> Scene | None:
    path = dataset.scene_file(scene_id)
    try:
        return load_scene(path)
    except Exception as error:  # the sheet is still useful without the scene outline
        logger.warning("top-down view of %s without its scene: %s", scene_id, error)
        return None


def _top_down(ax, sample: DatasetSample, scene: Scene | None, intrinsics: np.ndarray) -> None:
    from matplotlib.patches import Polygon

    path = sample.to_world(sample.trajectory)
    start = sample.start_position
    goal = sample.to_world(sample.goal[None])[0]
    points = np.vstack([path[:, :2], goal[None, :2]])
    centre = (points.min(axis=0) + points.max(axis=0)) / 2
    half = float((points.max(axis=0) - points.min(axis=0)).max()) / 2 + VIEW_MARGIN_M
    if scene is not None:
        band = (float(path[:, 2].min()) - 0.3, float(path[:, 2].max()) + 0.3)
        room = np.array(scene.bounds)
        ax.add_patch(
            Polygon(
                [room[0, :2], [room[1, 0], room[0, 1]], room[1, :2], [room[0, 0], room[1, 1]]],
                fill=False,
                edgecolor="black",
                linewidth=2,
            )
        )
        for box in scene.boxes:
            bottom, top = box.center[2] - box.size[2] / 2, box.center[2] + box.size[2] / 2
            # Solid: boxes the flight's altitude band cuts; faint: floor zones, beams and ceilings.
            flat = top < band[0] or bottom > band[1]
            c, s = math.cos(box.yaw), math.sin(box.yaw)
            hx, hy = box.size[0] / 2, box.size[1] / 2
            corners = [
                (box.center[0] + c * x - s * y, box.center[1] + s * x + c * y)
                for x, y in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))
            ]
            colour = MATERIAL_COLOURS.get(str(box.material), "#444444")
            ax.add_patch(
                Polygon(
                    corners,
                    facecolor=colour,
                    alpha=0.25 if flat else 0.85,
                    edgecolor="none" if flat else colour,
                )
            )
    # Camera field of view wedge from the start along the heading.
    fx, _, cx, _ = intrinsics
    half_fov = math.atan2(cx + 0.5, fx)
    yaw = sample.start_yaw
    reach = 3.0
    for side in (-1, 1):
        a = yaw + side * half_fov
        ax.plot(
            [start[0], start[0] + reach * math.cos(a)],
            [start[1], start[1] + reach * math.sin(a)],
            color="#f0c000",
            linewidth=0.8,
            linestyle="--",
        )
    v0_world = sample.T_world_ego[:3, :3] @ sample.v0
    ax.annotate(
        "",
        xy=start[:2] + v0_world[:2],
        xytext=start[:2],
        arrowprops={"arrowstyle": "->", "color": "#1f5fff", "lw": 1.5},
    )
    ax.plot(path[:, 0], path[:, 1], "-", color="#12a012", linewidth=2.2, label="expert")
    ax.plot(path[:, 0], path[:, 1], ".", color="#0a600a", markersize=3)
    ax.plot(
        *start[:2],
        marker="D",
        color="#ffd400",
        markeredgecolor="black",
        markersize=8,
        linestyle="none",
        label="start",
    )
    ax.plot(
        *goal[:2],
        marker="*",
        color="#e02020",
        markeredgecolor="black",
        markersize=13,
        linestyle="none",
        label="goal",
    )
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal", adjustable="box")
    ax.tick_params(labelsize=7)
    speed = float(np.linalg.norm(sample.v0))
    ax.set_xlabel(
        f"x [m]  |v0| {speed:.1f} m/s (blue)  goal {np.linalg.norm(sample.goal):.1f} m", fontsize=8
    )
    ax.legend(loc="upper right", fontsize=6, framealpha=0.7)
