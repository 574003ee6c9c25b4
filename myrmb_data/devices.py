"""Which torch device a command runs on: ``auto`` (CUDA when present), ``cpu``, ``cuda`` or ``cuda:N``."""

from __future__ import annotations

import re

from myrmb_data.errors import MyRMBError

DEVICE_HELP = "auto (cuda when present), cpu, cuda or cuda:N"


def resolve_device(spec: str) -> str:
    """The device string torch takes, or one line saying why ``spec`` cannot be used on this machine."""
    import torch

    spec = spec.strip().lower()
    if spec == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if spec == "cpu":
        return "cpu"
    m = re.fullmatch(r"cuda(?::(\d+))?", spec)
    if m is None:
        raise MyRMBError(f"unknown device {spec!r}; valid: {DEVICE_HELP}")
    if not torch.cuda.is_available():
        raise MyRMBError(f"--device {spec}: this machine has no CUDA GPU (torch {torch.__version__})")
    index = int(m.group(1) or 0)
    if index >= torch.cuda.device_count():
        raise MyRMBError(f"--device {spec}: only {torch.cuda.device_count()} CUDA device(s) here")
    return f"cuda:{index}"
