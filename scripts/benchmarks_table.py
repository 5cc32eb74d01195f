#!/usr/bin/env python3
"""Render the tables of docs/BENCHMARKS.md from docs/benchmarks.jsonl.

    trustnav bench NAME --json >> docs/benchmarks.jsonl
    python scripts/benchmarks_table.py            # stamp the new row, regenerate the tables
    python scripts/benchmarks_table.py --check    # exit 1 if the tables differ from the data

Each line of docs/benchmarks.jsonl is one row: the object `trustnav bench NAME --json` printed,
plus the keys that say where and when it ran (META_KEYS). A row may hold several runs of one
measurement in ``runs`` (a list of such objects); a field at the row level then applies to every
run, and a value may be text where only a range was recorded.

Rows lacking ``bench``, ``date``, ``machine`` or ``commit`` are completed before rendering
(``bench`` from the object's fields, ``date`` the present time, ``machine``
$TRUSTNAV_BENCH_MACHINE or the host name, ``commit`` git's HEAD) and written back to the file;
``--check`` never writes.

In docs/BENCHMARKS.md each bench's tables sit between ``<!-- benchmarks:NAME -->`` and
``<!-- /benchmarks:NAME -->``; the script replaces only what lies between the markers (the prose
around them is the file's own) and appends a section for a bench that has none. Per bench:
"Current" is the newest row (every row with the newest date), "History" every older row, newest
first.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "docs" / "benchmarks.jsonl"
DOC = ROOT / "docs" / "BENCHMARKS.md"

#: keys a row holds besides the bench's own output
META_KEYS = ("bench", "date", "machine", "load", "commit", "recorded_in", "args", "note", "runs")
#: the keys a row must have to be rendered; `complete` fills those missing
REQUIRED = ("bench", "date", "machine", "commit")
MISSING = "—"
#: marks a commit cell that names the commit which recorded the row (`recorded_in`)
RECORDED_MARK = "†"


class RowError(ValueError):
    """A line of the data file that cannot be rendered."""


# ------------------------------------------------------------------------------------------
# Reading and completing rows


def load_rows(path: Path) -> list[dict]:
    """The rows of a JSON-lines file, in file order (blank lines skipped)."""
    rows = []
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as error:
            raise RowError(f"{path}:{number}: not JSON: {error}") from None
        if not isinstance(row, dict):
            raise RowError(f"{path}:{number}: not a JSON object")
        rows.append(row)
    return rows


def dump_rows(rows: Iterable[dict]) -> str:
    return "".join(json.dumps(row, ensure_ascii=False) + "\n" for row in rows)


#: fields by which the output of each `trustnav bench NAME --json` is recognised
SIGNATURES = (
    ("bus", ("small", "frame")),
    ("dataset", ("samples_per_s",)),
    ("reliability", ("teacher_vlm_ms",)),
    ("mapping", ("update_ms",)),
    ("planner", ("plan_ms",)),
)


def infer_bench(row: dict) -> str | None:
    """The bench a row's figures come from: its ``bench`` key, else recognised by its fields."""
    if row.get("bench"):
        return str(row["bench"])
    sample = row["runs"][0] if row.get("runs") else row
    for name, fields in SIGNATURES:
        if all(field in sample for field in fields):
            return name
    return None


def head_commit(root: Path = ROOT) -> str:
    """git's short HEAD, with "-dirty" when tracked files differ from it; "unknown" without git."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return f"{commit}-dirty" if dirty else commit


def complete(row: dict, date: str, machine: str, commit: str) -> dict:
    """The row with the missing required keys filled in (the given values; bench inferred)."""
    filled = dict(row)
    if not filled.get("bench"):
        bench = infer_bench(row)
        if bench is None:
            raise RowError(f"cannot tell which bench printed this row; add a 'bench' key: {row}")
        filled["bench"] = bench
    for key, value in (("date", date), ("machine", machine), ("commit", commit)):
        if not filled.get(key) and not (key == "commit" and filled.get("recorded_in")):
            filled[key] = value
    return filled


def lacking(row: dict, keys: Iterable[str] = REQUIRED) -> list[str]:
    """The required keys a row lacks (``recorded_in`` stands in for ``commit``)."""
    return [
        key for key in keys if not row.get(key) and not (key == "commit" and row.get("recorded_in"))
    ]


def needs_completing(row: dict) -> bool:
    return bool(lacking(row))


# ------------------------------------------------------------------------------------------
# Cells


def lookup(run: dict, row: dict, path: str):
    """The value at a dotted path in the run, else in the row (row-level fields apply to every
    run); None where neither has it."""
    for source in (run, row):
        value = source
        for part in path.split("."):
            if not isinstance(value, dict) or part not in value:
                value = None
                break
            value = value[part]
        if value is not None:
            return value
    return None


def number(decimals: int) -> Callable[[object], str]:
    def fmt(value: object) -> str:
        if value is None:
            return MISSING
        if isinstance(value, bool) or not isinstance(value, int | float):
            return str(value)
        return f"{value:.{decimals}f}"

    return fmt


def trimmed(decimals: int) -> Callable[[object], str]:
    """At most ``decimals`` decimals, trailing zeros dropped down to one (13.0, 0.6, 4.06);
    integers as integers."""
    fixed = number(decimals)

    def fmt(value: object) -> str:
        if not isinstance(value, float):
            return text(value)
        cell = fixed(value)
        while cell.endswith("0") and not cell.endswith(".0"):
            cell = cell[:-1]
        return cell

    return fmt


def text(value: object) -> str:
    return MISSING if value is None else str(value)


@dataclass(frozen=True)
class Column:
    header: str
    #: dotted paths into a run; several are joined by " / " (e.g. p50 / p95)
    paths: tuple[str, ...]
    fmt: Callable[[object], str] = text

    def cell(self, run: dict, row: dict) -> str:
        values = [lookup(run, row, path) for path in self.paths]
        if all(v is None for v in values):
            return MISSING
        # a trailing part nobody recorded (a p95 of a run given as p50 only) is left out
        while len(values) > 1 and values[-1] is None:
            values.pop()
        return " / ".join(self.fmt(v) for v in values)


COLUMNS: dict[str, list[Column]] = {
    "bus": [
        Column("small p50 / p99 ms", ("small.p50_ms", "small.p99_ms"), number(3)),
        Column("small msg/s", ("small.msgs_per_s",), number(0)),
        Column("frame p50 / p99 ms", ("frame.p50_ms", "frame.p99_ms"), number(3)),
        Column("frame msg/s", ("frame.msgs_per_s",), number(0)),
    ],
    "dataset": [
        Column("samples/s", ("samples_per_s",), number(3)),
        Column("workers", ("workers",)),
        Column("resolution", ("resolution",)),
    ],
    "reliability": [
        Column(
            "student 240x320 / 480x640 ms", ("student_ms.240x320", "student_ms.480x640"), number(2)
        ),
        Column("network input", ("network_input",)),
        Column(
            "native 240x320 / 480x640 ms",
            ("student_ms_native.240x320", "student_ms_native.480x640"),
            number(2),
        ),
        Column("CLIPSeg ms", ("teacher_vlm_ms",), number(0)),
        Column("DINOv2-B ms", ("teacher_feat_ms",), number(0)),
        Column("VLM / student", ("ratio_vlm",), number(2)),
        Column("peak RSS MB", ("peak_rss_mb",), number(0)),
    ],
    "mapping": [
        Column(
            "320x240 p50 / p95 ms", ("update_ms.320x240.p50", "update_ms.320x240.p95"), number(2)
        ),
        Column(
            "640x480 p50 / p95 ms", ("update_ms.640x480.p50", "update_ms.640x480.p95"), number(2)
        ),
        Column("320x240 CPU p50 ms", ("update_cpu_ms.320x240.p50",), number(1)),
        Column(
            "stages at 320x240: observe / fuse / window / hard / soft ms",
            tuple(
                f"stage_ms_p50.320x240.{stage}"
                for stage in ("observe", "fuse", "window", "esdf_hard", "esdf_soft")
            ),
            trimmed(2),
        ),
        Column("peak RSS MB", ("peak_rss_mb",), trimmed(1)),
    ],
    "planner": [
        Column("default p50 / p95 ms", ("plan_ms.default.p50", "plan_ms.default.p95"), number(1)),
        Column("fast p50 / p95 ms", ("plan_ms.fast.p50", "plan_ms.fast.p95"), number(1)),
        Column("steps default / fast", ("steps.default", "steps.fast")),
        Column("peak RSS MB", ("peak_rss_mb",), number(0)),
    ],
    "flights": [
        Column("suite", ("suite",)),
        Column("workers", ("workers",)),
        Column("flights", ("flights",)),
        Column("mean flight (sim) s", ("mean_flight_sim_s",), number(1)),
        Column("wall s", ("wall_s",), number(1)),
        Column("flights / hour", ("flights_per_hour",), number(1)),
        Column("at 20 s", ("flights_per_hour_at_20s",), number(1)),
        Column("wall per sim second per worker", ("wall_per_sim_s",), number(2)),
    ],
}


def _leaves(value: dict, prefix: str = "") -> list[str]:
    paths = []
    for key, item in value.items():
        if not prefix and key in META_KEYS:
            continue
        path = f"{prefix}{key}"
        if isinstance(item, dict):
            paths.extend(_leaves(item, path + "."))
        elif not isinstance(item, list):
            paths.append(path)
    return paths


def columns_for(bench: str, rows: list[dict]) -> list[Column]:
    """The bench's columns; for a bench without a layout, one column per field its rows hold."""
    if bench in COLUMNS:
        return COLUMNS[bench]
    seen: dict[str, None] = {}
    for row in rows:
        for run in row.get("runs") or [row]:
            for path in _leaves(run) + _leaves(row):
                seen.setdefault(path, None)
    return [Column(path, (path,), trimmed(3)) for path in seen]


# ------------------------------------------------------------------------------------------
# Tables


def sort_key(row: dict) -> str:
    """Rows sort by the first "YYYY-MM-DD HH:MM" of their date (a date may be a range)."""
    match = re.match(r"\d{4}-\d{2}-\d{2}( \d{2}:\d{2})?", str(row.get("date", "")))
    return match.group(0) if match else ""


def escape(cell: str) -> str:
    return cell.replace("|", "\\|").replace("\n", " ")


def machine_cell(row: dict) -> str:
    machine = text(row.get("machine"))
    return f"{machine} ({row['load']})" if row.get("load") else machine


def commit_cell(row: dict) -> str:
    if row.get("commit"):
        return f"`{row['commit']}`"
    if row.get("recorded_in"):
        return f"`{row['recorded_in']}`{RECORDED_MARK}"
    return MISSING


def note_cell(row: dict) -> str:
    parts = []
    if row.get("args"):
        parts.append(f"`{row['args']}`")
    if row.get("note"):
        parts.append(str(row["note"]))
    return "; ".join(parts)


def figure_cell(column: Column, row: dict) -> str:
    runs = row.get("runs") or [row]
    cells = [column.cell(run, row) for run in runs]
    if len(set(cells)) == 1:
        return cells[0]
    return ", ".join(cells)


def table(rows: list[dict], columns: list[Column]) -> list[str]:
    headers = ["date", "machine", "commit", *(c.header for c in columns), "note"]
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for row in rows:
        cells = [
            text(row.get("date")),
            machine_cell(row),
            commit_cell(row),
            *(figure_cell(c, row) for c in columns),
            note_cell(row),
        ]
        lines.append("| " + " | ".join(escape(c) for c in cells) + " |")
    return lines


def render_bench(bench: str, rows: list[dict]) -> str:
    """The generated part of a bench's section: the current table, then the history table."""
    for row in rows:
        missing = lacking(row, ("date", "machine", "commit"))
        if missing:
            raise RowError(f"row lacks {', '.join(missing)}: {row}")
    ordered = sorted(rows, key=sort_key, reverse=True)  # stable: ties keep file order
    newest = sort_key(ordered[0])
    current = [r for r in ordered if sort_key(r) == newest]
    history = [r for r in ordered if sort_key(r) != newest]
    columns = columns_for(bench, rows)
    lines = ["Current:", "", *table(current, columns)]
    if history:
        lines += ["", "History (newest first):", "", *table(history, columns)]
    if any(not r.get("commit") and r.get("recorded_in") for r in rows):
        lines += [
            "",
            f"A commit marked {RECORDED_MARK} is the one that added the row to this file (the "
            "run's own commit was not recorded).",
        ]
    return "\n".join(lines)


def group(rows: list[dict]) -> dict[str, list[dict]]:
    by_bench: dict[str, list[dict]] = {}
    for row in rows:
        bench = infer_bench(row)
        if bench is None:
            raise RowError(f"cannot tell which bench printed this row; add a 'bench' key: {row}")
        by_bench.setdefault(bench, []).append(row)
    return by_bench


def _block(bench: str) -> re.Pattern[str]:
    name = re.escape(bench)
    return re.compile(rf"(<!-- benchmarks:{name} -->\n)(.*?)(<!-- /benchmarks:{name} -->)", re.S)


def render_document(document: str, rows: list[dict]) -> str:
    """The document with every bench's block regenerated from the rows; a bench without a block
    gets a section of its own at the end."""
    for bench, bench_rows in group(rows).items():
        generated = render_bench(bench, bench_rows)
        pattern = _block(bench)
        if pattern.search(document):
            document = pattern.sub(
                lambda m, g=generated: f"{m.group(1)}{g}\n{m.group(3)}", document, count=1
            )
        else:
            document = (
                document.rstrip("\n")
                + f"\n\n## {bench} (`trustnav bench {bench} --json`)\n\n"
                + f"<!-- benchmarks:{bench} -->\n{generated}\n<!-- /benchmarks:{bench} -->\n"
            )
    return document


# ------------------------------------------------------------------------------------------
# Command line


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=DATA, help="rows (default %(default)s)")
    parser.add_argument("--doc", type=Path, default=DOC, help="document (default %(default)s)")
    parser.add_argument(
        "--check",
        action="store_true",
        help="write nothing; exit 1 if a row lacks its date, machine or commit or the "
        "document's tables differ from the rows",
    )
    args = parser.parse_args(argv)
    try:
        rows = load_rows(args.data)
        incomplete = [i for i, row in enumerate(rows) if needs_completing(row)]
        if incomplete and args.check:
            print(f"{args.data}: rows {[i + 1 for i in incomplete]} lack date, machine or commit")
            return 1
        if incomplete:
            date = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
            machine = os.environ.get("TRUSTNAV_BENCH_MACHINE") or socket.gethostname()
            commit = head_commit(args.data.resolve().parent)
            for i in incomplete:
                rows[i] = complete(rows[i], date, machine, commit)
                print(
                    f"{args.data}: row {i + 1} ({rows[i]['bench']}) stamped {date}, "
                    f"{rows[i]['machine']}, {rows[i].get('commit') or rows[i].get('recorded_in')}",
                    file=sys.stderr,
                )
            args.data.write_text(dump_rows(rows), encoding="utf-8")
        document = args.doc.read_text(encoding="utf-8")
        rendered = render_document(document, rows)
    except RowError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.check:
        if rendered != document:
            print(f"{args.doc} differs from {args.data}: run python scripts/benchmarks_table.py")
            return 1
        return 0
    if rendered != document:
        args.doc.write_text(rendered, encoding="utf-8")
        print(f"wrote {args.doc}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
