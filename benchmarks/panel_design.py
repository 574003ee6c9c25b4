"""How reliable is a panel of narrower judges, and what does it cost? The measurement behind the default
panel's width (issue 43).

    python benchmarks/panel_design.py --widths 8 32 [--judges 2] [--references 150] [--out DIR]

For each width, builds a small dataset with the default build's judges (the paper preset's training:
its clean samples, steps, batch and learning rate) at that ResNet width, ``--references`` references per
task, labelled by a panel of ``--judges`` judges (seeds 0 ..), through ``build_dataset`` as
``build-dataset --judges K`` builds. Prints per task the panel's reliability as ``myrmb stats`` reports
it (two judges: their per-sample Spearman is the split-half figure), the Spearman-Brown projection to
larger panels, each judge's held-out competence, the build's criteria (``judge_report``), and the
seconds spent training and labelling. Judges come from and go to the usual policy cache; a width whose
judges are all cached costs only the labelling (``--cached-only`` skips a width that would train).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

from myrmb_data.build import BuildConfig, build_dataset, judge_training
from myrmb_data.judges.reference import cache_dir, cache_key
from myrmb_data.sources import get_source
from myrmb_data.stats.competence import judge_report, spearman_brown
from myrmb_data.tasks import TASKS
from myrmb_data.tasks.presets import PRESETS, Preset, register_preset


def register(width: int, references: int) -> Preset:
    """A preset ``panel-wW``: the paper preset's judge training at ``width``, ``references`` per task."""
    name = f"panel-w{width}"
    if name not in PRESETS:
        rows = PRESETS["paper"].tasks.items()
        tasks = {t: replace(r, references=references, judge=replace(r.judge, width=width)) for t, r in rows}
        register_preset(Preset(name, tasks=tasks))
    return PRESETS[name]


def uncached(cfg: BuildConfig) -> list[str]:
    """The judges of ``cfg`` that the policy cache does not hold (they would be trained)."""
    source = get_source(cfg.source)
    missing = []
    for task in TASKS:
        train = judge_training(cfg, task)
        for j in range(cfg.panel):
            key = cache_key(task, source, cfg.seed + j, train, device=cfg.device)
            if not (cache_dir() / f"{task}-{key}.pt").exists():
                missing.append(f"{task} judge {j}")
    return missing


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--widths", type=int, nargs="+", default=[8, 16, 32])
    ap.add_argument("--judges", type=int, default=2)
    ap.add_argument("--references", type=int, default=150)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("panel-design"))
    ap.add_argument("--cached-only", action="store_true", help="skip a width whose judges are not cached")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    results = {}
    for width in args.widths:
        cfg = BuildConfig("synthetic", register(width, args.references), seed=0, judges=args.judges)
        missing = uncached(cfg)
        if missing and args.cached_only:
            print(f"width {width}: skipped, not cached: {', '.join(missing)}")
            continue
        out = args.out / f"w{width}.h5"
        start = time.perf_counter()
        summary = build_dataset(out, cfg, force=True, workers=args.workers, log=lambda *_: None)
        wall = time.perf_counter() - start
        report = judge_report(out)
        stages = summary["stages"]
        results[width] = {"wall_s": wall, "trained": missing, "stages": stages, "report": report}
        print(f"\nwidth {width}: {wall:.0f} s ({len(missing)} judges trained)")
        for task in TASKS:
            rel, comp = report[task]["reliability"], report[task]["competence"]
            train_s = sum(v for k, v in stages.items() if k.startswith(f"train policy {task}"))
            r = rel["mean_pairwise_spearman"]
            project = "  ".join(f"K={k}: {spearman_brown(r, k):.3f}" for k in (2, 3, 5))
            print(
                f"  {task}: pairwise per sample {r:.3f}, split-half per cell "
                f"{rel['split_half_per_cell']:.3f}; projected {project}; training {train_s:.0f} s"
            )
            print(f"    competence {json.dumps(comp, default=float)[:300]}")
            print(f"    meaning {json.dumps(report[task]['meaning'], default=float)[:300]}")
        print(f"  stages (s): {json.dumps({k: round(v, 1) for k, v in stages.items()})}")
    (args.out / "panel_design.json").write_text(json.dumps(results, indent=2, default=float))


if __name__ == "__main__":
    main()
