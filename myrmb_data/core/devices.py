"""Which torch device a command runs on: ``auto`` (CUDA when present), ``cpu``, ``cuda`` or ``cuda:N``."""

from __future__ import annotations

import contextlib
import os
import re
import sys

from myrmb_data.core.errors import MyRMBError, setting

DEVICE_HELP = "auto (cuda when present), cpu, cuda or cuda:N"
PRECISIONS = ("auto", "fp32", "bf16")


# device nodes of a GPU torch.cuda can use: NVIDIA's driver, ROCm's (torch.cuda on AMD), WSL2's
_GPU_NODES = ("/dev/nvidiactl", "/dev/kfd", "/dev/dxg")


def resolve_device(spec: str) -> str:
    """The device string torch takes, or one line saying why ``spec`` cannot be used on this machine."""
    spec = spec.strip().lower()
    m = re.fullmatch(r"cuda(?::(\d+))?", spec)
    if spec not in ("cpu", "auto") and m is None:
        raise MyRMBError(f"unknown device {spec!r}; valid: {DEVICE_HELP}")
    if spec == "cpu":
        return "cpu"
    # without starting torch (seconds) where the machine has no GPU at all: a command scoring with
    # OpenCV never needs it, and a refusal need not wait for it
    if "torch" not in sys.modules and not _gpu_nodes():
        if spec == "auto":
            return "cpu"
        raise MyRMBError(f"{setting('device', spec)}: this machine has no CUDA GPU (no GPU device in /dev)")
    import torch

    if spec == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if not torch.cuda.is_available():
        raise MyRMBError(
            f"{setting('device', spec)}: this machine has no CUDA GPU (torch {torch.__version__})"
        )
    index = int(m.group(1) or 0)
    if index >= torch.cuda.device_count():
        raise MyRMBError(f"{setting('device', spec)}: only {torch.cuda.device_count()} CUDA device(s) here")
    return f"cuda:{index}"


def _gpu_nodes() -> bool:
    return any(os.path.exists(node) for node in _GPU_NODES)


def device_name(device: str) -> str:
    """What a file records about the device that computed it: ``cpu (x86_64)``, ``cuda (NVIDIA H100 ...)``."""
    import platform

    import torch

    dev = torch.device(device)
    if dev.type == "cuda":
        return f"cuda ({torch.cuda.get_device_name(dev)}, CUDA {torch.version.cuda})"
    return f"{dev.type} ({platform.machine()})"


def bf16_native(device) -> bool:
    """Whether ``device`` computes bf16 in hardware: a CUDA GPU that supports it, or a CPU with AMX or
    AVX-512 BF16. Elsewhere (an AVX2-only CPU, e.g. many laptops) oneDNN emulates bf16 and autocast is
    several times slower than fp32 (``benchmarks/training.py`` prints the ratio on the machine at hand)."""
    import torch

    dev = torch.device(device)
    if dev.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if dev.type != "cpu":
        return False
    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")  # torch >= 2.1
    return any(getattr(torch.cpu, name, lambda: False)() for name in probes)


def resolve_precision(precision: str, device) -> str:
    """``fp32`` or ``bf16``: ``auto`` is bf16 where ``device`` computes it in hardware, fp32 elsewhere."""
    if precision not in PRECISIONS:
        raise MyRMBError(f"unknown precision {precision!r}; valid: {', '.join(PRECISIONS)}")
    if precision == "auto":
        return "bf16" if bf16_native(device) else "fp32"
    return precision


@contextlib.contextmanager
def label_kernels(device):
    """Deterministic GPU kernels without TF32 for label embeddings (nothing to do on the CPU).

    cuDNN's autotuner picks convolution algorithms by timing, so two runs may sum in different orders;
    TF32 would round fp32 matmuls and convolutions to 10-bit mantissas. Both are turned off while labels
    are computed and restored after.
    """
    import torch

    if torch.device(device).type != "cuda":
        yield
        return
    saved = (
        torch.backends.cudnn.benchmark,
        torch.backends.cudnn.deterministic,
        torch.backends.cudnn.allow_tf32,
        torch.backends.cuda.matmul.allow_tf32,
    )
    torch.backends.cudnn.benchmark, torch.backends.cudnn.deterministic = False, True
    torch.backends.cudnn.allow_tf32 = torch.backends.cuda.matmul.allow_tf32 = False
    try:
        yield
    finally:
        (
            torch.backends.cudnn.benchmark,
            torch.backends.cudnn.deterministic,
            torch.backends.cudnn.allow_tf32,
            torch.backends.cuda.matmul.allow_tf32,
        ) = saved


def physical_memory() -> int | None:
    """This machine's physical memory in bytes (None where the OS does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


@contextlib.contextmanager
def torch_threads(n: int):
    """Run the enclosed torch work on exactly ``n`` intra-op threads."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)
