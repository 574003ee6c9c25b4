"""What limits a low-level label's meaning per sample? Other judges, a panel, and what the views show.

    python benchmarks/low_judge_meaning.py FILE [--judge CKPT ...] [--references 200] [--seed 0]

On the low-level references ``myrmb judge-agreement`` re-labels (the same seeded subset), prints for the
build's judge and for each ``--judge`` checkpoint: the clean MAE, the mean absolute change a distortion
makes to the judge's action, and the Spearman of ED with the rise of the judge's action error (all
distorted rows, and by Route step: 0-6, 7-13, 14 on) and the AUC of ED for the distortions that at
least double the judge's error (as ``myrmb stats``), and the Spearman of the judge's own action change
(mean absolute, over the four components) with the rise: a yardstick for what the judge's decisions
allow, not a bound (ED can pass it on a subset). Then the same for the panel of all of them (mean
action; mean of the EDs, each standardised over the distorted rows). For a build of the synthetic world
it also prints, over all its low-level references, the build's judge's clean MAE against how much of
the target clip the wrist views show (the fraction of the clip's box corners inside each wrist view,
averaged over the two). ``--references`` at least the build's count takes every reference (a whole
default build: ``--references 1000``).

The per-sample measure needs a distortion to move the decision by more than the judge's clean error (the
script prints, per level, the share of samples where it does and the Spearman of ED with the rise, and
the Spearman on the samples moved by more than the clean error and on the rest);
a judge of lower error that is also moved less gains nothing (the card's "The judge, and what a label
means" gives the numbers of the default build). A judge with more data or steps than the default is
trained with ``train_and_save(..., dataclasses.replace(get_preset("paper").policy("low"), n_train=...,
steps=...), ...)`` from ``myrmb_data.judges.reference``.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np
import torch

from myrmb_data.build import run_policy
from myrmb_data.judges.policy import PolicyConfig, decide
from myrmb_data.judges.reference import load_checkpoint
from myrmb_data.stats.competence import agreement_rows, auc, harmful, spearman
from myrmb_data.store import DatasetFile
from myrmb_data.tasks import task_spec

STEP_GROUPS = ((0, 7), (7, 14), (14, None))


def clip_in_view(seed: int, episodes: np.ndarray, world: str) -> np.ndarray:
    """Per reference of the synthetic world (version ``world``): the fraction of the target clip's box
    corners inside each wrist view, averaged over the two views."""
    from myrmb_data.sources.synthetic import scene as sc
    from myrmb_data.sources.synthetic.world import get_world, low_state

    signs = np.array(list(itertools.product((-1, 1), repeat=3)))
    out = np.empty(len(episodes))
    for n, i in enumerate(episodes):
        _, layout, k, _, grip, _ = low_state(seed, "reference", int(i), get_world(world))
        boxes = sc.clip_parts(layout, k)
        corners = np.concatenate([b.centre + (signs * b.half) @ b.R.T for b in boxes])
        cams = sc.cameras(layout, grip)
        out[n] = np.mean([cams[v].project(corners)[2].mean() for v in task_spec("low").views])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", type=Path)
    ap.add_argument("--judge", type=Path, action="append", default=[], help="another low-level judge")
    ap.add_argument("--references", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0, help="which references (as judge-agreement's --seed)")
    args = ap.parse_args()

    with DatasetFile(args.file, complete=True) as f:
        idx = f.index("low")
        chosen, rows = agreement_rows(f, "low", args.references, args.seed)
        ref, level = idx["ref_id"].to_numpy()[rows], idx["level"].to_numpy()[rows]
        position = {int(row): n for n, row in enumerate(rows)}
        ref_row = f.reference_rows("low")
        base = np.array([position[ref_row[int(r)]] for r in ref])  # each row's reference, in ``rows``
        step = f.column("low", "step", rows)
        judges = {"build's judge": (f.column("low", "policy_action", rows), f.column("low", "ed", rows))}
        target = f.column("low", "action", rows).astype(np.float64)
        if args.judge:  # the other judges' inputs (every view of every row: 2.5 GB for a whole build)
            keys = PolicyConfig.for_task("low").input_keys
            arrays = next(f.blocks("low", keys, rows, size=len(rows)))
        precision, threads = str(f.attrs.get("precision", "fp32")), int(f.attrs.get("label_threads", 2))
        source = f.attrs.get("source") or {}
        synthetic = source.get("source") == "synthetic"
        seed = int(f.attrs.get("seed", 0))
        all_refs = np.flatnonzero(idx["level"].to_numpy() == 0)
        episodes, clean_mae = f.column("low", "episode", all_refs), f.column("low", "policy_mae", all_refs)
    for ckpt in args.judge:
        policy, _, _ = load_checkpoint(ckpt, "low")
        out, emb = run_policy(policy, arrays, precision, threads)
        judges[str(ckpt)] = (
            decide(policy.cfg, torch.from_numpy(out)).numpy(),
            np.linalg.norm(emb - emb[base], axis=1),
        )
    dist = level > 0
    if len(judges) > 1:
        actions = np.mean([a for a, _ in judges.values()], axis=0)
        eds = np.mean([e / e[dist].std() for _, e in judges.values()], axis=0)
        judges[f"panel of {len(judges)}"] = (actions, eds)

    print(f"{args.file}: {len(chosen)} references, {int(dist.sum())} distorted samples")
    groups = [(lo, hi, dist & (step >= lo) & (step < (hi or step.max() + 1))) for lo, hi in STEP_GROUPS]
    head = " | ".join(f"steps {lo}-{hi - 1 if hi else 'end'}" for lo, hi, _ in groups)
    print(
        f"| judge | clean MAE | mean action change | Spearman(ED, rise) | {head} | AUC harmful "
        "| Spearman(action change, rise) |"
    )
    print("| --- " * (6 + len(groups)) + "|")
    errors = {}  # per judge: action error, its rise over the reference's, action change
    for name, (action, ed) in judges.items():
        error = np.abs(action.astype(np.float64) - target).mean(1)
        errors[name] = error, error - error[base], np.abs(action - action[base]).mean(1)
        _, rise, change = errors[name]
        by_step = " | ".join(f"{spearman(ed[m], rise[m]):.3f}" for _, _, m in groups)
        worse = harmful(rise[dist], error[base][dist])  # as ``myrmb stats``
        print(
            f"| {name} | {error[~dist].mean():.4f} | {change[dist].mean():.4f} | "
            f"{spearman(ed[dist], rise[dist]):.3f} | {by_step} | {auc(ed[dist], worse):.3f} | "
            f"{spearman(change[dist], rise[dist]):.3f} |"
        )
    # Why the per-sample figure is bounded: where a distortion moves the action by less than the judge's
    # clean error, the error is about as likely to fall as to rise (rise ~ change x the sign of the error)
    ed = judges["build's judge"][1]
    error, rise, change = errors["build's judge"]
    moved = dist & (change > error[base])
    print("the build's judge, by level: share of distorted samples whose action change exceeds the")
    print("reference's clean error / share whose error rises / Spearman(ED, rise)")
    for lv in sorted(set(level[dist].tolist())):
        m = level == lv
        rho = spearman(ed[m], rise[m])
        print(f"  level {lv}: {np.mean(moved[m]):.3f} / {np.mean(rise[m] > 0):.3f} / {rho:.3f}")
    m = dist & (level >= 2)
    print(f"  levels 2 on: Spearman(ED, rise) {spearman(ed[m], rise[m]):.3f}")
    print(
        f"Spearman(ED, rise) on the {int(moved.sum())} samples moved by more than the clean error: "
        f"{spearman(ed[moved], rise[moved]):.3f}; on the other {int((dist & ~moved).sum())}: "
        f"{spearman(ed[dist & ~moved], rise[dist & ~moved]):.3f}"
    )
    if synthetic:
        seen, error = clip_in_view(seed, episodes, source.get("world_version", "5")), clean_mae
        rho = spearman(seen, error)
        print(f"all {len(seen)} references, the target clip in the wrist views against the build's judge's")
        print(f"clean MAE (Spearman {rho:.3f}):")
        for lo, hi in ((0.0, 0.75), (0.75, 1.01)):
            m = (seen >= lo) & (seen < hi)
            if m.any():
                span = f"{lo:.2f} <= fraction < {min(hi, 1.0):.2f}"
                print(f"  {span}: {int(m.sum())} references, MAE {error[m].mean():.3f}")


if __name__ == "__main__":
    main()
