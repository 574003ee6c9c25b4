"""The libraries a build's bytes or a method's scores depend on, and their installed versions (read from
package metadata, so nothing heavy is imported): recorded in what the toolkit writes, and printed by
``myrmb --version``."""

from __future__ import annotations

from importlib import metadata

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
