"""Print the markdown tables of docs/results.md from the JSON files scripts/reproduce.sh writes.

    python scripts/results_table.py [runs/eval]
"""

import json
import sys
from pathlib import Path


def main() -> int:
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "runs/eval")
    print("| policy | layout | camera | success | distance travelled (m) | Manhattan (m) | time (s) "
          "| plants damaged | track error (px) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for path in sorted(root.glob("*/results.json")):
        s = json.loads(path.read_text())["summary"]
        policy = {"default": "PPO (shipped)"}.get(s["policy"], s["policy"])
        print(f"| {policy} | {s['layout']} | {s['camera']} | {100 * s['success_rate']:.2f} % "
              f"({s['successes']}/{s['episodes']}) | {s['mean_distance_travelled']:.2f} "
              f"| {s['mean_manhattan_distance']:.2f} | {s['mean_time']:.1f} | {s['mean_plants_damaged']:.2f} "
              f"| {s['mean_track_error']:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
