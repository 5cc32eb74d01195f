"""Per-flight metrics from a flight's trace, scored on the TRUE scene, and their aggregates.

A flight succeeds when it reaches the goal within the timeout with no contact. Contact: the
simulated vehicle came closer to true geometry than its radius (0.2 m, the demo's criterion).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence

import numpy as np

from trustnav_eval.flights.loop import FlightTrace

VEHICLE_RADIUS_M = 0.2
#: below this speed [m/s] the vehicle counts as standing still
STILL_SPEED_MPS = 0.2
#: a stall is standing still longer than this [s]
STALL_MIN_S = 5.0
#: orbiting: more path than ORBIT_FACTOR x ORBIT_RADIUS_M flown within ORBIT_RADIUS_M of the goal
ORBIT_RADIUS_M = 2.0
ORBIT_FACTOR = 3.0
#: the per-flight fields that repeat exactly when a flight is flown again (wall times do not)
OUTCOME_FIELDS = (
    "reached",
    "contact",
    "min_clearance_m",
    "time_s",
    "path_length_m",
    "stall_s",
    "orbit",
    "altitude_error_m",
    "plans",
    "degraded_share",
    "refusals",
    "c2t_p50_ms",
    "sim_s",
)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index ranges where ``mask`` is True."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def flight_metrics(
    trace: FlightTrace,
    goal: Sequence[float],
    distance: Callable[[np.ndarray], np.ndarray],
    requested_altitude_m: float,
    expert_time_s: float,
    expert_length_m: float,
) -> dict[str, float | bool | int]:
    """The per-flight metrics of the issue's list, over the flight proper (goal sent to goal
    reached, or to the timeout). ``distance``: the scene's true signed distance (N, 3) -> (N,)."""
    truth = np.asarray(trace.truth, dtype=np.float64).reshape(-1, 7)
    t = truth[:, 0]
    since = trace.goal_t if trace.goal_t is not None else 0.0
    until = trace.reached_t if trace.reached_t is not None else trace.end_t
    window = (t >= since) & (t <= until)
    p, v = truth[window, 1:4], truth[window, 4:7]
    # As the demo's report: over the flight proper (takeoff starts on the floor by design; the
    # pairs' takeoff columns are clear of geometry).
    min_clearance = float(np.min(distance(p))) if len(p) else math.inf
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1) if len(p) > 1 else np.zeros(0)
    path = float(steps.sum())
    time_s = until - since
    dt = np.diff(t[window]) if window.sum() > 1 else np.zeros(0)
    still = np.linalg.norm(v, axis=1) < STILL_SPEED_MPS
    stall = 0.0
    for a, b in _runs(still):
        span = float(t[window][b - 1] - t[window][a]) if b > a else 0.0
        if span > STALL_MIN_S:
            stall += span
    near = np.linalg.norm(p - np.asarray(goal, dtype=np.float64), axis=1) <= ORBIT_RADIUS_M
    near_path = float(steps[near[1:] & near[:-1]].sum()) if len(steps) else 0.0
    altitude_error = float(np.mean(np.abs(p[:, 2] - requested_altitude_m))) if len(p) else math.nan
    latencies = np.array([c for _, _, c in trace.plans if math.isfinite(c)], dtype=np.float64)
    n_plans = len(trace.plans)
    degraded = sum(1 for _, d, _ in trace.plans if d)
    reached = trace.reached_t is not None
    contact = bool(min_clearance < VEHICLE_RADIUS_M)
    return {
        "reached": reached,
        "contact": contact,
        "success": reached and not contact,
        "min_clearance_m": round(min_clearance, 4),
        "time_s": round(time_s, 3),
        "path_length_m": round(path, 3),
        "time_ratio": round(time_s / expert_time_s, 4) if reached and expert_time_s > 0 else None,
        "length_ratio": (
            round(path / expert_length_m, 4) if reached and expert_length_m > 0 else None
        ),
        "stall_s": round(stall, 3),
        "stalled": stall > 0.0,
        "orbit": near_path > ORBIT_FACTOR * ORBIT_RADIUS_M,
        "near_goal_path_m": round(near_path, 3),
        "altitude_error_m": round(altitude_error, 4),
        "plans": n_plans,
        "degraded_share": round(degraded / n_plans, 4) if n_plans else None,
        "refusals": sum(1 for _, decision, _ in trace.events if decision == "reject"),
        "brakes": sum(1 for _, decision, _ in trace.events if decision == "brake"),
        "c2t_p50_ms": round(float(np.percentile(latencies, 50)) * 1e3, 1)
        if latencies.size
        else None,
        "c2t_p95_ms": round(float(np.percentile(latencies, 95)) * 1e3, 1)
        if latencies.size
        else None,
        "sim_s": round(trace.end_t, 3),
        "held_s": round(float(dt[still[1:]].sum()) if len(dt) else 0.0, 3),
    }


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default); (nan, nan) for n = 0."""
    if n == 0:
        return math.nan, math.nan
    p = successes / n
    denominator = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    return max(0.0, centre - half), min(1.0, centre + half)


def aggregate(rows: Iterable[dict]) -> dict:
    """Rates with Wilson 95 % intervals and medians over finished flights (rows without an
    error): success, contact, orbit, stall; median time and path ratios to the expert."""
    rows = [r for r in rows if not r.get("error")]
    n = len(rows)

    def rate(key: str) -> tuple[float, list[float]]:
        k = sum(1 for r in rows if r.get(key))
        low, high = wilson(k, n)
        return (k / n if n else math.nan), [round(low, 4), round(high, 4)]

    success, success_ci = rate("success")
    contact, contact_ci = rate("contact")
    orbit, orbit_ci = rate("orbit")
    stalled, stall_ci = rate("stalled")

    def median(key: str) -> float | None:
        values = [r[key] for r in rows if r.get(key) is not None]
        return round(float(np.median(values)), 4) if values else None

    return {
        "n_flights": n,
        "success_rate": round(success, 4) if n else None,
        "success_ci95": success_ci,
        "contact_rate": round(contact, 4) if n else None,
        "contact_ci95": contact_ci,
        "orbit_rate": round(orbit, 4) if n else None,
        "orbit_ci95": orbit_ci,
        "stall_rate": round(stalled, 4) if n else None,
        "stall_ci95": stall_ci,
        "median_time_ratio": median("time_ratio"),
        "median_length_ratio": median("length_ratio"),
        "mean_altitude_error_m": (
            round(float(np.nanmean([r.get("altitude_error_m", np.nan) for r in rows])), 4)
            if n
            else None
        ),
        "c2t_p50_ms": median("c2t_p50_ms"),
    }
