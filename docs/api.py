"""Build the API reference (HTML, from the docstrings) of the modules that own the package's entry points.

    python docs/api.py [OUT]          # default: docs/api/ (not committed); open OUT/index.html

pdoc cannot follow ``myrmb_data``'s lazily loaded exports, so it is given their modules (``_EXPORTS``),
each with its submodules, and the package's own page.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import pdoc

import myrmb_data


def modules() -> list[str]:
    owners = set(myrmb_data._EXPORTS.values()) | {module for module, _ in myrmb_data._RENAMED.values()}
    return [
        "myrmb_data",
        *sorted(owners | {"myrmb_data.exports", "myrmb_data.distortions.albu", "myrmb_data.tasks"}),
    ]


def main(argv: list[str]) -> None:
    out = Path(argv[0]) if argv else Path(__file__).parent / "api"
    with warnings.catch_warnings():  # the package's lazy names, each documented on its module's page
        warnings.filterwarnings("ignore", message="Found '.*' in myrmb_data.__all__, but it does not resolve")
        pdoc.pdoc(*modules(), output_directory=out)
    print(f"wrote {out / 'index.html'}")


if __name__ == "__main__":
    main(sys.argv[1:])
