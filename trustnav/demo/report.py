"""What a demo flight measured, from what was seen on the bus, against the TRUE scene.

Pure functions over recorded states, plans and statuses; the plot shows the flight at a glance.
"""

from dataclasses import dataclass, field

import numpy as np

from trustnav_schemas.messages import (
    ReliabilityMap,
    RgbdFrame,
    ServiceStatus,
    Trajectory,
    VehicleState,
)

VEHICLE_RADIUS_M = 0.2


@dataclass
class FlightLog:
    """Everything the demo keeps of one vehicle's flight (times are epoch ns)."""

    namespace: str
    states: list[VehicleState] = field(default_factory=list)
    plans: list[Trajectory] = field(default_factory=list)
    snapshots: list[tuple[RgbdFrame, ReliabilityMap]] = field(default_factory=list)
    statuses: dict[tuple[str, str], ServiceStatus] = field(default_factory=dict)
    goal_sent_ns: int | None = None
    reached_ns: int | None = None
    land_sent_ns: int | None = None
    events: list[str] = field(default_factory=list)


def flown_positions(
    log: FlightLog, since_ns: int | None = None, until_ns: int | None = None
) -> np.ndarray:
    """(N, 3) world positions of the states between ``since_ns`` and ``until_ns``."""
    rows = [
        s.pose.position
        for s in log.states
        if (since_ns is None or s.stamp_ns >= since_ns)
        and (until_ns is None or s.stamp_ns <= until_ns)
    ]
    return np.asarray(rows, dtype=np.float64).reshape(-1, 3)


def flight_window(log: FlightLog) -> tuple[int | None, int | None]:
    """(since_ns, until_ns) of the flight proper, None = open: from the goal to reaching it (or to
    the landing command if it never did); take-off and landing touch the floor by design."""
    return log.goal_sent_ns, log.reached_ns or log.land_sent_ns


def path_length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum()) if len(points) > 1 else 0.0


def service_summary(statuses: dict[tuple[str, str], ServiceStatus]) -> dict:
    """Per service: instances, state, latencies (p50/p95 ms), counters, input/output rates."""
    out: dict[str, dict] = {}
    for (service, instance), status in sorted(statuses.items()):
        entry = out.setdefault(
            service, {"instances": [], "latency_ms": {}, "rates_hz": {}, "counters": {}}
        )
        entry["instances"].append(
            {"instance": instance, "state": status.state, "uptime_s": round(status.uptime_s, 1)}
        )
        for name, stats in status.latencies_ms.items():
            entry["latency_ms"][name] = {"p50": round(stats.p50, 2), "p95": round(stats.p95, 2)}
        for key, stream in status.streams.items():
            if "/status/" not in key:
                entry["rates_hz"][f"{stream.direction}:{key.split('/', 2)[-1]}"] = round(
                    stream.rate_hz, 2
                )
        entry["counters"].update(status.counters)
    return out


def summarise(
    log: FlightLog,
    distance_fn,
    goal: tuple[float, float, float],
    tolerance_m: float,
    duration_s: float,
) -> dict:
    """The demo's summary.json for one vehicle. ``distance_fn``: (N, 3) -> true signed distance."""
    since_ns, until_ns = flight_window(log)
    airborne = flown_positions(log, since_ns=since_ns, until_ns=until_ns)
    clearance = distance_fn(airborne) if len(airborne) else np.array([np.inf])
    final = flown_positions(log)[-1] if log.states else np.full(3, np.nan)
    flight_s = (
        (log.reached_ns or (log.states[-1].stamp_ns if log.states else 0)) - (log.goal_sent_ns or 0)
    ) / 1e9
    plans = [p for p in log.plans if log.goal_sent_ns is None or p.stamp_ns >= log.goal_sent_ns]
    return {
        "reached": log.reached_ns is not None,
        "contact": bool(float(np.min(clearance)) < VEHICLE_RADIUS_M),
        "min_clearance_m": round(float(np.min(clearance)), 3),
        "duration_s": round(duration_s, 1),
        "flight_time_s": round(max(flight_s, 0.0), 1),
        "path_length_m": round(path_length(airborne), 2),
        "final_goal_distance_m": round(float(np.linalg.norm(final - np.asarray(goal))), 2),
        "goal_tolerance_m": tolerance_m,
        "replan_hz": round(len(plans) / flight_s, 2) if flight_s > 0 else 0.0,
        "degraded_plans": sum(1 for p in plans if p.degraded),
        "services": service_summary(log.statuses),
        "events": log.events,
    }


def plot(path, scene, logs: list[FlightLog], summaries: list[dict], distance_fn=None) -> None:
    """report.png: top-down true scene with hazards, flown paths, plans over time; beside it the
    true clearance and the altitude over the flight (a top-down view cannot tell a box flown over
    from one flown through); below, the camera with its reliability map at a few moments.
    ``distance_fn``: (N, 3) -> true signed distance; without it the clearance panel is left out."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    snapshots = [snap for log in logs for snap in log.snapshots][:4]
    fig = plt.figure(figsize=(18, 9), constrained_layout=True)
    columns = max(4, len(snapshots))
    grid = fig.add_gridspec(3 if snapshots else 2, columns + 2)
    ax = fig.add_subplot(grid[:2, :columns])
    _plot_timelines(
        fig.add_subplot(grid[0, columns:]), fig.add_subplot(grid[1, columns:]), logs, distance_fn
    )
    (x0, y0, _), (x1, y1, _) = scene.bounds
    draw_scene_top(ax, scene)
    for i, log in enumerate(logs):
        for plan in log.plans[:: max(1, len(log.plans) // 40)]:
            ax.plot(plan.waypoints[:, 0], plan.waypoints[:, 1], color="#66bb6a", lw=0.6, alpha=0.5)
        flown = flown_positions(log)
        if len(flown):
            ax.plot(
                flown[:, 0],
                flown[:, 1],
                color=("#d32f2f", "#1565c0")[i % 2],
                lw=2.5,
                label=f"{log.namespace} flown",
            )
    if scene.start:
        ax.plot(*scene.start[:2], "D", color="#fdd835", ms=11, mec="k", label="start")
    if scene.goal:
        ax.plot(*scene.goal[:2], "o", color="#43a047", ms=12, mec="k", label="goal")
    for material, colour in MATERIAL_COLOURS.items():
        ax.plot([], [], "s", color=colour, ms=10, label=material)
    ax.plot([], [], color="#66bb6a", lw=1, label="planned (over time)")
    ax.set_aspect("equal")
    ax.set_xlim(x0 - 0.3, x1 + 0.3)
    ax.set_ylim(y0 - 0.3, y1 + 0.3)
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    headline = "; ".join(
        f"{log.namespace}: {'REACHED' if s['reached'] else 'NOT reached'}, "
        f"{'CONTACT' if s['contact'] else 'no contact'}, min clearance {s['min_clearance_m']:.2f} m, "
        f"{s['path_length_m']:.1f} m in {s['flight_time_s']:.0f} s"
        for log, s in zip(logs, summaries, strict=True)
    )
    ax.set_title(f"{scene.name} (true geometry, top-down): {headline}", fontsize=10)
    ax.legend(loc="upper left", fontsize=8, ncol=2, framealpha=0.8)
    for j, (frame, rel) in enumerate(snapshots):
        image_ax = fig.add_subplot(grid[2, j])
        image_ax.imshow(frame.rgb)
        image_ax.imshow(rel.as_float(), cmap="RdYlGn", vmin=0, vmax=1, alpha=0.45)
        x, y, _ = frame.T_world_camera.position
        image_ax.set_title(f"camera at ({x:.1f}, {y:.1f}): red = unreliable", fontsize=8)
        image_ax.axis("off")
    fig.savefig(path, dpi=90)
    plt.close(fig)


#: top-down colour of each material
MATERIAL_COLOURS = {
    "diffuse": "#9e9e9e",
    "glass": "#29b6f6",
    "mirror": "#ab47bc",
    "glossy": "#ffe082",
    "emitter": "#ff7043",
}


def draw_scene_top(ax, scene) -> None:
    """The scene's room and boxes from above on a matplotlib axis. Glossy floor first, panes
    last, so nothing hides a pane of glass; a box that spans most of the room (a floor or a
    ceiling modelled as a box) or hangs above flight height (a roof, a lintel) is outlined only,
    so it does not sheet over what stands under it."""
    from matplotlib.patches import Polygon

    (x0, y0, _), (x1, y1, _) = scene.bounds
    ax.add_patch(
        Polygon([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], closed=True, fill=False, lw=2, ec="k")
    )
    room_area = (x1 - x0) * (y1 - y0)
    for box in sorted(
        scene.boxes, key=lambda b: (b.material != "glossy", b.material in ("glass", "mirror"))
    ):
        c, s = np.cos(box.yaw), np.sin(box.yaw)
        hx, hy = box.size[0] / 2, box.size[1] / 2
        corners = [
            (box.center[0] + c * dx - s * dy, box.center[1] + s * dx + c * dy)
            for dx, dy in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))
        ]
        material = str(getattr(box.material, "value", box.material))
        colour = MATERIAL_COLOURS.get(material, "#9e9e9e")
        if material == "emitter":  # lamps and skylights hang under the ceiling: outline only
            ax.add_patch(Polygon(corners, closed=True, fill=False, ec=colour, lw=1.5, hatch="xx"))
        elif material in ("glass", "mirror"):  # thin panes: a thick stroke so they show
            ax.add_patch(Polygon(corners, closed=True, fc=colour, ec=colour, lw=4))
        elif box.size[0] * box.size[1] > 0.5 * room_area or box.center[2] - box.size[2] / 2 > 2.2:
            # A floor or a ceiling modelled as a box, or a roof or a lintel above flight height:
            # outlined, so it does not hide what stands under it.
            ax.add_patch(Polygon(corners, closed=True, fill=False, ec=colour, lw=1, ls="--"))
        else:
            alpha = 0.45 if material == "glossy" else 0.9
            ax.add_patch(Polygon(corners, closed=True, fc=colour, ec="none", alpha=alpha))


def _plot_timelines(clearance_ax, altitude_ax, logs: list[FlightLog], distance_fn) -> None:
    """True clearance (with the vehicle radius: below it is contact) and altitude over time."""
    for i, log in enumerate(logs):
        if not log.states:
            continue
        t0 = log.goal_sent_ns or log.states[0].stamp_ns
        stamps = np.array([s.stamp_ns for s in log.states])
        t = (stamps - t0) / 1e9
        flown = flown_positions(log)
        colour = ("#d32f2f", "#1565c0")[i % 2]
        if distance_fn is not None:
            # The window summarise() judges.
            since_ns, until_ns = flight_window(log)
            window = np.ones(len(stamps), bool)
            if since_ns is not None:
                window &= stamps >= since_ns
            if until_ns is not None:
                window &= stamps <= until_ns
            if window.any():
                clearance_ax.plot(
                    t[window], distance_fn(flown[window]), color=colour, lw=1.5, label=log.namespace
                )
        altitude_ax.plot(t, flown[:, 2], color=colour, lw=1.5, label=log.namespace)
        for ax in (clearance_ax, altitude_ax):
            if log.reached_ns is not None:
                ax.axvline((log.reached_ns - t0) / 1e9, color=colour, ls=":", lw=1)
    clearance_ax.axhline(VEHICLE_RADIUS_M, color="k", ls="--", lw=1, label="vehicle radius")
    clearance_ax.set_ylim(bottom=0)
    title = "true clearance [m], goal sent to reached (dotted)"
    clearance_ax.set_title(title if distance_fn else "true clearance: not available", fontsize=9)
    clearance_ax.legend(fontsize=7, loc="upper right")
    altitude_ax.set_title("altitude [m] over time since the goal [s]", fontsize=9)
    altitude_ax.set_xlabel("t [s]")
    for ax in (clearance_ax, altitude_ax):
        ax.grid(alpha=0.3)
