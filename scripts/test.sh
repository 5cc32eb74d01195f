#!/usr/bin/env bash
# Sets up (with dev tools) and runs the checks CI runs: ruff lint, ruff format check, pytest.
# Extra arguments go to pytest, e.g. scripts/test.sh tests/schemas -x
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh --dev
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/python -m pytest "$@"
