"""DATASET_CARD.md's generated blocks: the tables that code owns are printed from the code.

Blocks sit between ``<!-- BEGIN name -->`` and ``<!-- END name -->``; ``myrmb card`` rewrites them and
``myrmb card --check`` fails if the card has drifted from the code.
"""

from __future__ import annotations

import re
from pathlib import Path

from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.fileio import atomic_target, require_file
from myrmb_data.tasks import TASKS

CARD = Path(__file__).resolve().parents[2] / "DATASET_CARD.md"
LICENSE = "mit"  # the toolkit's and the synthetic world's data; Luo et al.'s data keeps its own terms
CITATION = """@article{wang_myrmb,
  title   = {Distortion-Resilient Robotic Imitation Learning for Autonomous Cable Routing},
  author  = {Wang, Hao and Ou, Fu-Zhao and Wang, Shiqi and Wan, Zhaolin and Fan, Xiaopeng},
  journal = {IEEE Transactions (under review)}
}
@article{luo2024multi,
  title   = {Multi-Stage Cable Routing through Hierarchical Imitation Learning},
  author  = {Luo, Jianlan and Xu, Charles and Geng, Xinyang and Feng, Gilbert and Fang, Kuan and Tan, Liam and
             Schaal, Stefan and Levine, Sergey},
  journal = {IEEE Transactions on Robotics},
  year    = {2024}
}"""


def fields_markdown() -> str:
    """Every dataset field with its dtype and per-row shape, from the store's schema table."""
    from myrmb_data.store import FIELDS, SCHEMA_VERSION, stored_path

    groups = ", ".join(f"`{t}`" for t in TASKS)
    rows = [
        f"Schema version {SCHEMA_VERSION}. Each task group ({groups}) holds N rows.",
        "",
        "| field | tasks | dtype | shape per row | meaning |",
        "| --- | --- | --- | --- | --- |",
    ]
    for f in FIELDS:
        paths = sorted({stored_path(f, t) for t in f.tasks})
        shape = "(" + ", ".join(str(s) for s in f.shape) + ("," if len(f.shape) == 1 else "") + ")"
        dtype = f"ASCII string (S{f.dtype.itemsize})" if f.dtype.kind == "S" else str(f.dtype)
        names = "`" + "`, `".join(paths) + "`"
        rows.append(f"| {names} | {', '.join(f.tasks)} | {dtype} | {shape} | {f.description} |")
    return "\n".join(rows)


def blocks() -> dict[str, str]:
    from myrmb_data import distortions

    return {
        "distortion-table": distortions.table_markdown(),
        "fields": fields_markdown(),
        "citation": f"```bibtex\n{CITATION}\n```",
    }


def render(text: str) -> str:
    for name, body in blocks().items():
        pattern = re.compile(
            rf"(<!-- BEGIN {re.escape(name)} -->\n).*?(<!-- END {re.escape(name)} -->)", re.S
        )
        if not pattern.search(text):
            raise MyRMBError(f"no block {name!r} (add <!-- BEGIN {name} --> ... <!-- END {name} -->)")
        text = pattern.sub(lambda m, body=body: m.group(1) + body + "\n" + m.group(2), text)
    return text


def checkout_card() -> Path:
    """The source checkout's card; one line where this install has none (a wheel ships no card)."""
    if not CARD.is_file():
        raise MyRMBError(
            f"no DATASET_CARD.md beside this install's package ({CARD.parent}): `myrmb card` keeps a "
            "source checkout's card in step with the code; give a card's path (`myrmb card PATH`)"
        )
    return CARD


def update(path: Path = CARD, check: bool = False) -> bool:
    """Rewrite the generated blocks; with ``check``, only report whether they are current."""
    path = require_file(path, "card")
    try:
        old = path.read_text(encoding="utf-8")
        new = render(old)
    except UnicodeDecodeError:
        raise MyRMBError(f"{path}: not a text file (UTF-8), not a card") from None
    except MyRMBError as exc:
        raise MyRMBError(f"{path}: {exc}") from None
    if not check and new != old:
        with atomic_target(path, force=True) as tmp:
            tmp.write_text(new)
    return new == old
