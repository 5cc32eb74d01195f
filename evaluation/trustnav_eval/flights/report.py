"""What a run of flights measured: flights.csv, flights.json, report.md and the failure gallery.

Rates are over finished flights with Wilson 95 % intervals. Ablations are compared with ours on
the same flights: each row gives the success and contact of ours with the rule off against ours
with every rule on, over the flights both flew.
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from trustnav_eval.flights.metrics import OUTCOME_FIELDS, aggregate

#: flights.csv: the job, the outcome fields, then the expert's reference and the run's cost
CSV_COLUMNS = (
    *("flight_id", "suite", "family", "layout", "method", "ablation", "crosses", "success"),
    *OUTCOME_FIELDS,
    *("time_ratio", "length_ratio", "expert_time_s", "expert_length_m", "c2t_p95_ms"),
    *("timeout_s", "wall_s", "error"),
)


def summary(rows: list[dict], run: dict) -> dict:
    """flights.json: the run, then ours overall and per family, every method, every ablation."""
    ours = [r for r in rows if r["method"] == "ours" and not r.get("ablation")]
    by_family: dict[str, list[dict]] = defaultdict(list)
    for r in ours:
        by_family[r["family"]].append(r)
    by_method: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        if not r.get("ablation"):
            by_method[r["method"]].append(r)
    overall = aggregate(ours)
    return {
        "run": run,
        **overall,
        "errors": sum(1 for r in rows if r.get("error")),
        "per_family": {f: aggregate(rs) for f, rs in sorted(by_family.items())},
        "per_method": {m: _method_summary(rs, by_family) for m, rs in by_method.items()},
        "ablations": ablation_table(rows),
    }


def _method_summary(rows: list[dict], _families) -> dict:
    families: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        families[r["family"]].append(r)
    return {
        **aggregate(rows),
        "per_family": {f: aggregate(rs) for f, rs in sorted(families.items())},
    }


def ablation_table(rows: list[dict]) -> dict[str, dict]:
    """Per ablation: its aggregates and those of ours on the same flights, and the differences
    (rule off minus on) of success and contact."""
    ours = {r["flight_id"]: r for r in rows if r["method"] == "ours" and not r.get("ablation")}
    by_ablation: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        if r.get("ablation"):
            by_ablation[r["ablation"]].append(r)
    table = {}
    for name, ablated in sorted(by_ablation.items()):
        paired = [r for r in ablated if r["flight_id"] in ours and not r.get("error")]
        base = [ours[r["flight_id"]] for r in paired if not ours[r["flight_id"]].get("error")]
        paired = [r for r in paired if not ours[r["flight_id"]].get("error")]
        off, on = aggregate(paired), aggregate(base)
        table[name] = {
            "n_flights": off["n_flights"],
            "off": off,
            "on": on,
            "success_delta": _delta(off["success_rate"], on["success_rate"]),
            "success_delta_ci95": paired_delta_ci(paired, base, "success"),
            "contact_delta": _delta(off["contact_rate"], on["contact_rate"]),
            "contact_delta_ci95": paired_delta_ci(paired, base, "contact"),
            "flights_changed": sum(
                1 for r in paired if bool(r.get("success")) != bool(ours[r["flight_id"]]["success"])
            ),
        }
    return table


def paired_delta_ci(
    off: list[dict], on: list[dict], key: str, resamples: int = 2000
) -> list[float] | None:
    """95 % bootstrap interval of rate(off) - rate(on) over the same flights (resampled in
    pairs, a fixed seed: the report is reproducible)."""
    if not off:
        return None
    a = np.array([bool(r.get(key)) for r in off], dtype=np.float64)
    b = np.array([bool(r.get(key)) for r in on], dtype=np.float64)
    rng = np.random.default_rng(0)
    picks = rng.integers(0, len(a), size=(resamples, len(a)))
    deltas = a[picks].mean(axis=1) - b[picks].mean(axis=1)
    return [
        round(float(np.percentile(deltas, 2.5)), 4),
        round(float(np.percentile(deltas, 97.5)), 4),
    ]


def _delta(a, b):
    return None if a is None or b is None else round(a - b, 4)


def write_csv(rows: list[dict], path: Path) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, CSV_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for r in sorted(rows, key=lambda r: (r["method"], r.get("ablation", ""), r["flight_id"])):
            writer.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in CSV_COLUMNS})


def _pct(rate, ci=None) -> str:
    if rate is None or (isinstance(rate, float) and math.isnan(rate)):
        return "–"
    text = f"{100 * rate:.1f} %"
    if ci and not any(c is None or math.isnan(c) for c in ci):
        text += f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"
    return text


def _num(value, digits: int = 2) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def markdown(result: dict, command: str) -> str:
    """report.md: the tables of flights.json for a reader."""
    lines = [
        "# Closed-loop flights",
        "",
        f"Command: `{command}`",
        "",
        f"Suite `{result['run'].get('suite')}`, {result['n_flights']} flights of ours, "
        f"{result['errors']} flight(s) that raised an error (in no rate). Rates with Wilson 95 % "
        "intervals; time and path against the expert's on the true map.",
        "",
        "## Methods",
        "",
        "| method | flights | success | contact | orbit | stall | median time / expert | "
        "median path / expert | altitude error, m |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, m in result["per_method"].items():
        lines.append(
            f"| {name} | {m['n_flights']} | {_pct(m['success_rate'], m['success_ci95'])} | "
            f"{_pct(m['contact_rate'], m['contact_ci95'])} | {_pct(m['orbit_rate'])} | "
            f"{_pct(m['stall_rate'])} | {_num(m['median_time_ratio'])} | "
            f"{_num(m['median_length_ratio'])} | {_num(m['mean_altitude_error_m'])} |"
        )
    lines += [
        "",
        "## Ours per family",
        "",
        "| family | flights | success | contact | orbit | stall | median time / expert |",
        "|---|---|---|---|---|---|---|",
    ]
    for family, f in result["per_family"].items():
        lines.append(
            f"| {family} | {f['n_flights']} | {_pct(f['success_rate'], f['success_ci95'])} | "
            f"{_pct(f['contact_rate'], f['contact_ci95'])} | {_pct(f['orbit_rate'])} | "
            f"{_pct(f['stall_rate'])} | {_num(f['median_time_ratio'])} |"
        )
    if result["ablations"]:
        lines += [
            "",
            "## Ablations (ours with one rule off, on the same flights)",
            "",
            "| switched off | flights | success off | success on | Δ success [95 %] | "
            "contact off | contact on | Δ contact [95 %] | flights changed |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for name, a in result["ablations"].items():
            lines.append(
                f"| {name} | {a['n_flights']} | "
                f"{_pct(a['off']['success_rate'], a['off']['success_ci95'])} | "
                f"{_pct(a['on']['success_rate'], a['on']['success_ci95'])} | "
                f"{_signed(a['success_delta'], a['success_delta_ci95'])} | "
                f"{_pct(a['off']['contact_rate'], a['off']['contact_ci95'])} | "
                f"{_pct(a['on']['contact_rate'], a['on']['contact_ci95'])} | "
                f"{_signed(a['contact_delta'], a['contact_delta_ci95'])} | {a['flights_changed']} |"
            )
    return "\n".join(lines) + "\n"


def _signed(delta, ci=None) -> str:
    if delta is None:
        return "–"
    text = f"{100 * delta:+.1f} pts"
    if ci:
        text += f" [{100 * ci[0]:+.1f}, {100 * ci[1]:+.1f}]"
    return text


def gallery(rows: list[dict], path: Path, scenes: dict, max_panels: int = 48) -> int:
    """Top-down views of every failed flight (not reached, or contact), as the demo's report
    draws the scene; returns the number of panels drawn (0: no file written)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from trustnav.demo.report import draw_scene_top

    failed = [r for r in rows if not r.get("error") and not r.get("success") and r.get("path")]
    failed = failed[:max_panels]
    if not failed:
        return 0
    cols = min(4, len(failed))
    rows_n = math.ceil(len(failed) / cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(4.2 * cols, 3.6 * rows_n), squeeze=False)
    for ax in axes.flat[len(failed) :]:
        ax.axis("off")
    for ax, r in zip(axes.flat, failed, strict=False):
        scene = scenes.get(r["layout"])
        if scene is not None:
            draw_scene_top(ax, scene)
        xyz = [p for p in r["path"]]
        if xyz:
            ax.plot([p[0] for p in xyz], [p[1] for p in xyz], "-", color="tab:blue", lw=1.2)
        start, goal = r.get("start"), r.get("goal")
        if start:
            ax.plot(start[0], start[1], "go", ms=5)
        if goal:
            ax.plot(goal[0], goal[1], "r*", ms=9)
        why = "contact" if r.get("contact") else ("orbit" if r.get("orbit") else "timeout")
        label = r["method"] + (f" −{r['ablation']}" if r.get("ablation") else "")
        ax.set_title(f"{r['flight_id']}\n{label}: {why}", fontsize=7)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return len(failed)


def write_all(rows: list[dict], out: Path, run: dict, command: str, scenes: dict) -> dict:
    """Every output file of a run; returns flights.json's content."""
    result = summary(rows, run)
    write_csv(rows, out / "flights.csv")
    (out / "flights.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "report.md").write_text(markdown(result, command))
    result["gallery_panels"] = gallery(rows, out / "failures.png", scenes)
    return result
