"""docs/BENCHMARKS.md's tables are what scripts/benchmarks_table.py renders from
docs/benchmarks.jsonl, so the document cannot drift from the data."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "docs" / "benchmarks.jsonl"
DOC = ROOT / "docs" / "BENCHMARKS.md"


def _load_script():
    spec = importlib.util.spec_from_file_location(
        "benchmarks_table", ROOT / "scripts" / "benchmarks_table.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


bt = _load_script()


def test_the_document_is_what_the_data_renders():
    rows = bt.load_rows(DATA)
    document = DOC.read_text(encoding="utf-8")
    assert bt.render_document(document, rows) == document, (
        "docs/BENCHMARKS.md differs from docs/benchmarks.jsonl: run python scripts/benchmarks_table.py"
    )


def test_every_recorded_row_says_where_and_when_it_ran():
    rows = bt.load_rows(DATA)
    assert rows
    for row in rows:
        assert not bt.needs_completing(row), row
        assert bt.infer_bench(row) in bt.COLUMNS, row


def test_check_mode_passes_on_the_repository_and_writes_nothing():
    before = DATA.read_bytes(), DOC.read_bytes()
    assert bt.main(["--check"]) == 0
    assert (DATA.read_bytes(), DOC.read_bytes()) == before


DOCUMENT = """# Benchmarks

## Mapping (`trustnav bench mapping --json`)

Prose stays.

<!-- benchmarks:mapping -->
stale table
<!-- /benchmarks:mapping -->

Prose after the table stays too.
"""


def _mapping(p50: float, p95: float) -> dict:
    return {
        "update_ms": {"320x240": {"p50": p50, "p95": p95}, "640x480": {"p50": 20.0, "p95": 25.5}},
        "update_cpu_ms": {"320x240": {"p50": p50 - 0.04, "p95": p95}},
        "stage_ms_p50": {
            "320x240": {
                "observe": 8.0,
                "fuse": 3.52,
                "window": 0.6,
                "esdf_hard": 7.0,
                "esdf_soft": 2.5,
            }
        },
        "peak_rss_mb": 180.0,
        "grid": [80, 80, 30],
        "resolution_m": 0.1,
    }


def test_synthetic_rows_render_current_then_history():
    old = {"bench": "mapping", "date": "2026-01-01 10:00 UTC", "machine": "m1", "commit": "aaa"}
    old |= _mapping(30.0, 40.0)
    # an untagged bench object, recognised by its fields; several runs in one row, the peak
    # memory recorded for the row as a range
    runs = [_mapping(21.0, 25.0), _mapping(22.5, 26.0)]
    for run in runs:
        del run["peak_rss_mb"]
    new = {
        "date": "2026-02-01 09:00–09:05 UTC",
        "machine": "m1",
        "load": "quiet",
        "recorded_in": "bbb",
        "runs": runs,
        "peak_rss_mb": "179–181",
        "args": "--threads 2",
        "note": "two runs",
    }
    rendered = bt.render_document(DOCUMENT, [new, old])  # file order does not matter
    block = rendered.split("<!-- benchmarks:mapping -->\n")[1].split(
        "<!-- /benchmarks:mapping -->"
    )[0]
    assert rendered.startswith(DOCUMENT.split("<!-- benchmarks:mapping -->")[0])
    assert rendered.endswith("<!-- /benchmarks:mapping -->\n\nProse after the table stays too.\n")
    assert "stale table" not in rendered
    lines = block.splitlines()
    assert lines[0] == "Current:"
    current = lines[4]
    assert current.startswith("| 2026-02-01 09:00–09:05 UTC | m1 (quiet) | `bbb`† | ")
    assert "| 21.00 / 25.00, 22.50 / 26.00 |" in current
    assert "| 20.00 / 25.50 |" in current  # the same in both runs: shown once
    assert "| 21.0, 22.5 |" in current  # CPU p50, one decimal
    assert "| 8.0 / 3.52 / 0.6 / 7.0 / 2.5 |" in current
    assert "| 179–181 |" in current  # row-level text applies to every run
    assert current.endswith("| `--threads 2`; two runs |")
    history = lines[lines.index("History (newest first):") + 4]
    assert history.startswith("| 2026-01-01 10:00 UTC | m1 | `aaa` | 30.00 / 40.00 |")
    assert "A commit marked † is the one that added the row" in block
    # rendering is idempotent
    assert bt.render_document(rendered, [new, old]) == rendered


def test_a_bench_without_a_section_gets_one_and_unknown_fields_get_columns():
    row = {"bench": "widget", "date": "2026-03-01 08:00 UTC", "machine": "m2", "commit": "ccc"}
    row |= {"speed": {"p50": 1.25}, "label": "x"}
    rendered = bt.render_document("# Benchmarks\n", [row])
    assert "## widget (`trustnav bench widget --json`)" in rendered
    assert "| date | machine | commit | speed.p50 | label | note |" in rendered
    assert "| 2026-03-01 08:00 UTC | m2 | `ccc` | 1.25 | x |  |" in rendered


def test_rows_appended_by_the_bench_command_are_stamped(tmp_path):
    data = tmp_path / "benchmarks.jsonl"
    doc = tmp_path / "BENCHMARKS.md"
    printed = {"samples_per_s": 14.5, "workers": 2, "resolution": "320x240"}
    data.write_text(json.dumps(printed) + "\n")
    doc.write_text("# Benchmarks\n")
    assert bt.main(["--data", str(data), "--doc", str(doc), "--check"]) == 1
    assert bt.main(["--data", str(data), "--doc", str(doc)]) == 0
    (row,) = bt.load_rows(data)
    assert row["bench"] == "dataset"
    assert row["date"].endswith(" UTC") and row["machine"] and row["commit"]
    assert "| 14.500 | 2 | 320x240 |" in doc.read_text()
    assert bt.main(["--data", str(data), "--doc", str(doc), "--check"]) == 0


def test_a_row_of_no_known_bench_is_refused():
    with pytest.raises(bt.RowError, match="bench"):
        bt.render_document("", [{"date": "2026-01-01 00:00 UTC", "x": 1}])
