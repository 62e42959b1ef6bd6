#!/usr/bin/env python3
"""The decision rule of configs/experiments/penalty-scale.toml, applied to the committed runs.

Reads each run's last metrics row (iteration 599) from results/penalty-scale/runs and prints,
per instance: COPS-CG's "-100" mean, the primary setting's mean (thesis 0.01 none on the full
variants, thesis 0.005 none on the noise ones), the share of the gap to the thesis it closes,
Welch's p against the "-100" runs of the same seeds, and whether TRPO "-10" is within the
thesis' error bars. Needs Python 3 and scipy (for Welch's t distribution).

    python3 results/penalty-scale/decision.py
"""

import csv
import gzip
import math
import pathlib
import sys

from scipy import stats

RUNS = pathlib.Path(__file__).resolve().parent / "runs"
METRIC = "rollout/disc_return_mean"
THESIS_COPS = {"fvrs-5-5-full": (2.14, 0.08), "fvrs-5-5-noise": (1.94, 0.12),
               "fvrs-5-7-full": (2.66, 0.14), "fvrs-5-7-noise": (2.45, 0.10),
               "fvrs-7-8-full": (1.66, 0.17), "fvrs-7-8-noise": (1.32, 0.15)}
THESIS_TRPO = {"fvrs-5-5-full": (1.50, 0.23), "fvrs-5-5-noise": (1.24, 0.02),
               "fvrs-5-7-full": (1.80, 0.20), "fvrs-5-7-noise": (2.01, 0.02),
               "fvrs-7-8-full": (1.28, 0.32), "fvrs-7-8-noise": (1.22, 0.28)}


def last_values(env, row):
    """The last iteration's value of every seed of one cell, seed order."""
    values = []
    for seed in range(1, 6):
        d = RUNS / f"{env}__{row}__s{seed}"
        path = d / "metrics.csv.gz"
        if not path.exists():
            continue
        with gzip.open(path, "rt") as f:
            rows = list(csv.DictReader(f))
        values.append(float(rows[-1][METRIC]))
    return values


def mean(v):
    return sum(v) / len(v)


def main():
    closed, trpo_ok, moved = 0, 0, 0
    print("| instance | -100 | primary | gap closed | p vs -100 | TRPO -10 (thesis) |")
    print("|---|---|---|---|---|---|")
    for env, (t_mean, _) in THESIS_COPS.items():
        primary = "cops-cg_-10_thesis_0.01_none" if env.endswith("full") else "cops-cg_-10_thesis_0.005_none"
        base, new = last_values(env, "cops-cg_-100"), last_values(env, primary)
        trpo = last_values(env, "trpo_-10")
        if len(base) < 2 or len(new) < 2 or len(trpo) < 2:
            print(f"| {env} | not all runs are finished |")
            continue
        gap = t_mean - mean(base)
        share = (mean(new) - mean(base)) / gap if gap > 0 else math.inf
        p = stats.ttest_ind(new, base, equal_var=False).pvalue
        tm, ts = THESIS_TRPO[env]
        within = abs(mean(trpo) - tm) <= ts
        closed += share >= 0.5 and p < 0.05
        trpo_ok += within
        moved += abs(mean(new) - mean(base)) >= 0.1
        print(f"| {env} | {mean(base):.2f} | {mean(new):.2f} | {share:.0%} | {p:.2g} | "
              f"{mean(trpo):.2f} ({tm:.2f} +- {ts:.2f}): {'within' if within else 'outside'} |")
    print()
    print(f"half the gap closed with p < 0.05 on {closed} of 6; TRPO within the thesis' "
          f"error bars on {trpo_ok} of 6; COPS-CG moved by 0.1 or more on {moved} of 6")
    if closed >= 3 and trpo_ok >= 4:
        print("decision: CONFIRMED")
    elif moved == 0:
        print("decision: REJECTED")
    else:
        print("decision: undecided")
    return 0


if __name__ == "__main__":
    sys.exit(main())
