#!/usr/bin/env python3
"""Picks each FVRS variant's COPS-CG cell from the grid search on penalty -10, as the thesis
did: the best mean discounted return at the last iteration on the small instance, (5,5),
serves all three sizes. Reads table.csv beside this file (`launcher reproduce
grid-search-p10`); prints the winner, the cells not significantly below it (Welch's t-test,
p < 0.05, the table's bold), and the runner-up."""

import csv
import os

here = os.path.dirname(os.path.abspath(__file__))
rows = [
    r
    for r in csv.DictReader(open(os.path.join(here, "table.csv")))
    if r["metric"] == "rollout/disc_return_mean"
]
for env in ["fvrs-5-5-full", "fvrs-5-5-noise"]:
    cells = sorted(
        (r for r in rows if r["env"] == env),
        key=lambda r: -float(r["mean"]),
    )
    incomplete = [c["row"] for c in cells if int(c["seeds"]) < 5]
    print(f"{env}: {len(cells)} cells" + (f", incomplete: {incomplete}" if incomplete else ""))
    for rank, c in enumerate(cells[:6], 1):
        mark = " (bold)" if c["bold"] == "1" else ""
        print(f"  {rank}. {c['row']:32s} {float(c['mean']):.2f} +- {float(c['std']):.2f}{mark}")
