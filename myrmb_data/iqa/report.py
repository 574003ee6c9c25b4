"""``myrmb report``: eval-iqa result files -> the paper's IQA table, as Markdown and CSV."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from myrmb_data.errors import MyRMBError
from myrmb_data.fileio import atomic_target


def load_results(paths: list[Path]) -> list[dict]:
    out = []
    for p in map(Path, paths):
        try:
            data = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise MyRMBError(f"{p}: not a readable result file ({exc})") from None
        for r in data if isinstance(data, list) else [data]:
            if not isinstance(r, dict) or not {"method", "task", "criteria"} <= set(r):
                raise MyRMBError(f"{p}: not an eval-iqa result (needs method, task, criteria)")
            out.append(r)
    return out


def table(results: list[dict]) -> pd.DataFrame:
    rows = [
        {
            "level": r["task"],
            "method": r["method"],
            "split": r.get("split"),
            "n": r.get("n"),
            **{k.upper(): r["criteria"][k] for k in ("plcc", "srcc", "krcc", "rmse")},
        }
        for r in results
    ]
    df = pd.DataFrame(rows)
    order = {"high": 0, "low": 1}
    return df.sort_values(["level", "SRCC"], key=lambda s: s.map(order) if s.name == "level" else -s)


def write_report(paths: list[Path], out: Path) -> str:
    df = table(load_results(paths))
    lines = ["| Level | Method | PLCC | SRCC | KRCC | RMSE |", "| --- | --- | --- | --- | --- | --- |"]
    for _, r in df.iterrows():
        lines.append(
            f"| {r.level} | {r.method} | {r.PLCC:.4f} | {r.SRCC:.4f} | {r.KRCC:.4f} | {r.RMSE:.4f} |"
        )
    md = "\n".join(lines) + "\n"
    out = Path(out)
    with atomic_target(out, force=True) as tmp:
        tmp.write_text(md)
    with atomic_target(out.with_suffix(".csv"), force=True) as tmp:
        df.to_csv(tmp, index=False, float_format="%.6f")
    return md
