"""Perception vs scripted truth on the seeded crossing family (docs/PERCEPTION.md).

``python -m stap_drake.cli.perception_campaign --n 8 --seed 1 [--workers 2] [--json F]``
runs each crossing of :func:`stap_drake.experiments.crossings.families.make_crossings`
once with the scripted truth and once per camera set-up (30 and 15 frames/s, 0 and
50 ms latency), and prints one table row per set-up. Collisions, clearance and
tracking error are measured against the truth in every case.
"""

import argparse
import json

from stap_drake.experiments.perception_campaign import run_campaign, summarize_rows


def main(argv=None) -> int:
    """Runs the campaign, prints its table and writes ``--json`` if asked."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--json", default=None, help="write the rows and the table here")
    args = ap.parse_args(argv)
    rows = run_campaign(args.n, args.seed, args.workers)
    table = summarize_rows(rows)
    for label, s in table.items():
        print(label, json.dumps(s))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"n": args.n, "seed": args.seed, "table": table, "rows": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
