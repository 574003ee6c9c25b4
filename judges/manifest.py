"""Write myrmb_judges/MANIFEST.json from the frozen judge files beside it, and print the ``frozen.PANEL``
entries that pin them (judges/make.sh runs it last).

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
    for j in judges:
        print(f'    FrozenJudge("{j["task"]}", {j["seed"]}, "{j["key"]}",')
        print(f'                "{j["sha256"]}",')
        print(f'                "{j["fp32_sha256"]}"),')


if __name__ == "__main__":
    main()
