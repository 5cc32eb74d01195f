"""`trustnav bench mapping --json` prints one JSON object with the issue's fields."""

import json

import typer
from typer.testing import CliRunner

from trustnav_mapping import bench, cli


def test_bench_json_has_the_issue_fields(monkeypatch):
    assert bench.RESOLUTIONS == ((320, 240), (640, 480))
    monkeypatch.setattr(bench, "RESOLUTIONS", ((80, 60), (160, 120)))  # same code, quicker
    app = typer.Typer()
    app.command("mapping")(cli.bench)
    app.command("service")(cli.service)
    result = CliRunner().invoke(app, ["mapping", "--json", "--frames", "5"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout.strip().splitlines()[-1])
    for size in ("80x60", "160x120"):
        stats = out["update_ms"][size]
        assert 0 < stats["p50"] <= stats["p95"]
        stages = out["stage_ms_p50"][size]
        assert set(stages) == {"observe", "fuse", "window", "esdf_hard", "esdf_soft"}
        assert all(ms >= 0 for ms in stages.values()) and sum(stages.values()) > 0
    assert out["peak_rss_mb"] > 0 and out["grid"] == [80, 80, 30]


def test_cli_module_imports_no_heavy_packages():
    import subprocess
    import sys

    code = (
        "import sys, trustnav_mapping.cli; "
        "print(sorted(m for m in ('numpy', 'edt', 'zenoh', 'scipy') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
