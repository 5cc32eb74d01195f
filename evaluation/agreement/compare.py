"""The agreement table of run.sh: per pair, the demo's summary.json against the eval's row."""

import json
import sys
from pathlib import Path


def main(out: Path) -> None:
    rows = {}
    for line in (out / "eval" / "flights.jsonl").read_text().splitlines():
        row = json.loads(line)
        rows[row["layout"].removeprefix("file-")] = row
    print("| pair | demo reached | eval reached | demo contact | eval contact | demo s | eval s |")
    print("|---|---|---|---|---|---|---|")
    reached = contact = n = 0
    for summary_file in sorted((out / "demo").glob("*/summary.json")):
        name = summary_file.parent.name
        demo, flight = json.loads(summary_file.read_text()), rows[name]
        n += 1
        reached += demo["reached"] == flight["reached"]
        contact += demo["contact"] == flight["contact"]
        print(
            f"| {name} | {demo['reached']} | {flight['reached']} | {demo['contact']} | "
            f"{flight['contact']} | {demo['flight_time_s']} | {flight['time_s']} |"
        )
    print(f"\nagree on reached: {reached} of {n}; on contact: {contact} of {n}")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "runs/agreement"))
