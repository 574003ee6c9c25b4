"""What ``myrmb --version`` reports: the toolkit, the formats it writes, and the libraries a build's bytes
or a method's scores depend on (read from package metadata, so nothing heavy is imported)."""

from __future__ import annotations

import platform
from importlib import metadata

from myrmb_data import __version__

# Distributions whose exact versions matter: the content digest (OpenCV, simplejpeg, numpy, torch, h5py),
# the deep methods (piq, lpips, open-clip-torch), the command line (typer).
LIBRARIES = (
    "torch",
    "torchvision",
    "numpy",
    "opencv-python-headless",
    "simplejpeg",
    "h5py",
    "scipy",
    "pandas",
    "piq",
    "lpips",
    "open-clip-torch",
    "typer",
)


def library_versions() -> dict[str, str | None]:
    """Installed version of each of ``LIBRARIES``; None where it is not installed."""
    out: dict[str, str | None] = {}
    for name in LIBRARIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def version_report() -> str:
    from myrmb_data.sources.synthetic.world import WORLD_VERSION
    from myrmb_data.store import SCHEMA_VERSION

    lines = [
        f"myrmb {__version__} (dataset schema {SCHEMA_VERSION}, synthetic world {WORLD_VERSION})",
        f"python {platform.python_version()}",
    ]
    lines += [f"{name} {v or 'not installed'}" for name, v in library_versions().items()]
    return "\n".join(lines)
