#!/usr/bin/env bash
# The demo and `trustnav eval flights` on the same ten start/goal pairs (scenes/: the demo hall,
# the three hand-written scenes, six validation-suite pairs), then the agreement table.
#   evaluation/agreement/run.sh [OUT]     (default runs/agreement; about 25 min on 2 cores)
# Run it on a quiet machine: the demo flies in real time and its outcome moves with the load.
set -euo pipefail
cd "$(dirname "$0")/../.."
out=${1:-runs/agreement}
scenes=evaluation/agreement/scenes
mkdir -p "$out/demo"
for f in "$scenes"/*.json; do
  name=$(basename "$f" .json)
  [[ -f $out/demo/$name/summary.json ]] && continue
  .venv/bin/trustnav demo --scene "$f" --timeout 90 --out "$out/demo/$name" >"$out/demo-$name.log" 2>&1 || true
  rm -f "$out/demo/$name/flight.mcap"  # 0.5-1.3 GB each; summary.json is what is compared
done
[[ -f $out/eval/flights.jsonl ]] || .venv/bin/trustnav eval flights --scene-files "$scenes" \
  --flights 10 --timeout 90 --out "$out/eval"
.venv/bin/python evaluation/agreement/compare.py "$out"
