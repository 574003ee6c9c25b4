"""Is one leaderboard entry's lead real? A paired bootstrap over references of the SRCC difference.

    python baselines/paired.py myrmb.h5 --task low --entry myrmb-multi-view-iqa-cpu-preset \
        [--board leaderboard] [--labels judge2.csv | --rows-of judge2.csv] [--draws 1000] [--seed 0]

Scores every entry of the board on the task's test rows, against the build's labels or, with
``--labels``, a ``task,sample_id,q`` CSV (a second judge's, from ``myrmb judge-agreement --out``; the
rows it labels; ``--rows-of`` the same rows with the build's labels, the other column of a two-judge
table), and for each other entry prints SRCC(entry) - SRCC(other) with a 95% percentile interval
over draws that resample whole references with replacement, the same draws for both methods, and the
share of draws in which the entry is not ahead. Two methods' intervals from ``eval-iqa`` overlap far
more than their difference varies: both are scored on the same samples, which this pairing keeps.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.seeding import rng
from myrmb_data.iqa.evaluate import read_predictions, relabel, select_rows
from myrmb_data.stats.competence import spearman as srcc
from myrmb_data.store import DatasetFile


def paired(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", type=Path)
    ap.add_argument("--task", choices=("high", "low"), required=True)
    ap.add_argument("--entry", required=True, help="the board entry whose lead is tested (its file stem)")
    ap.add_argument("--board", type=Path, default=Path("leaderboard"))
    ap.add_argument("--labels", type=Path, help="score against these labels instead of the build's q")
    ap.add_argument("--rows-of", type=Path, help="only the rows this labels CSV holds, with the build's q")
    ap.add_argument("--draws", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    with DatasetFile(args.file, complete=True) as f:
        rows = select_rows(f, args.task, "test", False)
    scores = {}
    for meta_path in sorted((args.board / "submissions").glob(f"*-{args.task}.json")):
        meta = json.loads(meta_path.read_text())
        sign = 1.0 if meta["meta"]["higher_is_better"] else -1.0  # SRCC of "higher = better quality"
        name = meta_path.name.removesuffix(f"-{args.task}.json")
        scores[name] = sign * read_predictions(meta_path.parent / meta["predictions"], rows)
    if args.entry not in scores:
        raise MyRMBError(
            f"{args.board}: no {args.task}-level entry {args.entry!r} (entries: {', '.join(scores)})"
        )
    q, keep = rows.q.copy(), np.ones(len(rows.q), bool)
    if args.rows_of is not None:  # the build's labels, on the rows a labels CSV holds
        keep &= np.isin(rows.index, relabel(rows, args.rows_of, args.task).index)
    if args.labels is not None:
        sub = relabel(rows, args.labels, args.task)  # in the order of rows
        mine = np.isin(rows.index, sub.index)
        q[mine], keep = sub.q, keep & mine
    q = q[keep]
    scores = {k: v[keep] for k, v in scores.items()}
    refs, inverse = np.unique(rows.ref_id[keep], return_inverse=True)
    members = [np.flatnonzero(inverse == g) for g in range(len(refs))]
    gen = rng(args.seed, "paired-bootstrap", args.task)
    draws = [
        np.concatenate([members[g] for g in gen.integers(0, len(refs), len(refs))]) for _ in range(args.draws)
    ]
    labels = args.labels or "the build's labels" + (f" (the rows of {args.rows_of})" if args.rows_of else "")
    print(
        f"{args.file} {args.task}, test rows against {labels}: {int(keep.sum())} rows, {len(refs)} references"
    )
    mine, mine_point = scores[args.entry], srcc(scores[args.entry], q)
    mine_drawn = np.array([srcc(mine[d], q[d]) for d in draws])  # the same draws for every other entry
    print(f"{args.entry}: SRCC {mine_point:.3f}")
    for name, other in scores.items():
        if name == args.entry:
            continue
        diff = mine_drawn - np.array([srcc(other[d], q[d]) for d in draws])
        lo, hi = np.quantile(diff, [0.025, 0.975])
        point = mine_point - srcc(other, q)
        print(
            f"  - {name} (SRCC {srcc(other, q):.3f}): {point:+.3f} [{lo:+.3f}, {hi:+.3f}], "
            f"not ahead in {np.mean(diff <= 0):.1%} of {args.draws} draws"
        )


def main() -> None:
    try:
        paired()
    except MyRMBError as exc:  # bad input: one line, exit 2, as the CLI does
        print(f"paired.py: error: {exc}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
