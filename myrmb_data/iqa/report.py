"""``myrmb report``: eval-iqa result files -> the paper's IQA table, as Markdown and CSV."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.fileio import atomic_target, check_writable, read_json, same_file
from myrmb_data.iqa.criteria import CRITERIA
from myrmb_data.tasks import TASKS

# What a result was scored against: one table compares methods on the same build, split and labels.
SCORED_ON = ("dataset_digest", "split", "labels", "include_references")


def load_results(paths: list[Path]) -> list[dict]:
    """Every eval-iqa result in ``paths`` (a file holds one result or a list of them), checked: each
    is a result, all were scored on the same labels (``SCORED_ON``), and no method comes twice."""
    out = []
    scored_on: tuple[Path, dict] | None = None  # the first result's file and what it was scored on
    where: dict[tuple[str, str], Path] = {}  # (task, method) -> its file
    for p in map(Path, paths):
        data = read_json(p, "result file")
        results = data if isinstance(data, list) else [data]
        if not results:
            raise MyRMBError(f"{p}: holds no eval-iqa result (an empty list)")
        for r in results:
            if not isinstance(r, dict) or not {"method", "task", "criteria"} <= set(r):
                raise MyRMBError(f"{p}: not an eval-iqa result (needs method, task, criteria)")
            crit = r["criteria"]
            if r["task"] not in TASKS or not (
                isinstance(crit, dict)
                and all(
                    isinstance(crit.get(k), (int, float)) and not isinstance(crit.get(k), bool)
                    for k in CRITERIA
                )
            ):
                raise MyRMBError(
                    f"{p}: not an eval-iqa result (task must be {' or '.join(TASKS)}, criteria must give "
                    f"{', '.join(CRITERIA)} as numbers)"
                )
            on = {k: r.get(k) for k in SCORED_ON}
            if scored_on is None:
                scored_on = (p, on)
            q, seen = scored_on
            if on != seen:
                diff = "; ".join(
                    f"{k} {on[k]!r} here, {seen[k]!r} there" for k in SCORED_ON if on[k] != seen[k]
                )
                raise MyRMBError(
                    f"{p}: scored on other labels than {q} ({diff}); a table compares methods scored on "
                    "one build, split and labels"
                )
            key = (r["task"], r["method"])
            if key in where:
                raise MyRMBError(
                    f"{p}: a second {key[1]} result for the {key[0]} level (the first is in {where[key]})"
                )
            where[key] = p
            out.append(r)
    return out


def table(results: list[dict]) -> pd.DataFrame:
    rows = [
        {
            "level": r["task"],
            "method": r["method"],
            "split": r.get("split"),
            "n": r.get("n"),
            **{k.upper(): r["criteria"][k] for k in CRITERIA},
        }
        for r in results
    ]
    df = pd.DataFrame(rows)
    order = {t: i for i, t in enumerate(TASKS)}
    return df.sort_values(["level", "SRCC"], key=lambda s: s.map(order) if s.name == "level" else -s)


def write_report(paths: list[Path], out: Path, force: bool = False) -> str:
    """The Markdown table at ``out`` and a CSV beside it; neither may be one of the inputs."""
    out = Path(out)
    csv = out.with_suffix(".csv")
    if same_file(out, csv):
        raise MyRMBError(f"{out}: the Markdown table needs another suffix than .csv (the CSV goes beside it)")
    for target in (out, csv):
        check_writable(target, force, paths)
    df = table(load_results(paths))
    lines = ["| Level | Method | PLCC | SRCC | KRCC | RMSE |", "| --- | --- | --- | --- | --- | --- |"]
    for _, r in df.iterrows():
        lines.append(
            f"| {r.level} | {r.method} | {r.PLCC:.4f} | {r.SRCC:.4f} | {r.KRCC:.4f} | {r.RMSE:.4f} |"
        )
    md = "\n".join(lines) + "\n"
    with atomic_target(out, force, paths) as tmp:
        tmp.write_text(md)
    with atomic_target(csv, force, paths) as tmp:
        df.to_csv(tmp, index=False, float_format="%.6f")
    return md
