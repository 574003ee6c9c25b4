"""Write myrmb_judges/MANIFEST.json from the frozen judge files beside it, and print each task's
``shipped`` entries of the paper preset that pin them (``myrmb_data/tasks/presets.py``; judges/make.sh
runs it last).

    python judges/manifest.py
"""

from __future__ import annotations

import json
from pathlib import Path

import myrmb_data  # noqa: F401  (pins the kernels before torch starts)

# isort: split
from myrmb_data.core import checkpoints
from myrmb_data.core.fileio import file_sha256
from myrmb_data.judges.reference import CHECKPOINT_FORMAT, description_key, description_of

HERE = Path(__file__).resolve().parent / "myrmb_judges"


def main() -> None:
    judges = []
    for path in sorted(HERE.glob("*-*.pt")):
        info, _ = checkpoints.read(path, CHECKPOINT_FORMAT, "reference-policy")
        task, seed = info["config"]["task"], info["data"]["seed"]
        judges.append(
            {
                "file": path.name,
                "task": task,
                "seed": seed,
                "sha256": file_sha256(path),
                "fp32_sha256": info["stored"]["from_sha256"],
                "key": description_key(description_of(info)),
                "training": info["training"],
                "metrics": info["metrics"],
                "trained_on": info.get("trained_on"),
                "toolkit_version": info["toolkit_version"],
            }
        )
    (HERE / "MANIFEST.json").write_text(json.dumps({"panel": "1", "judges": judges}, indent=1) + "\n")
    for task in dict.fromkeys(j["task"] for j in judges):
        print(f'    "{task}": (')
        for j in (j for j in judges if j["task"] == task):
            print(f'        ShippedJudge({j["seed"]}, "{j["key"]}", "{j["sha256"]}", "{j["fp32_sha256"]}"),')
        print("    ),")


if __name__ == "__main__":
    main()
