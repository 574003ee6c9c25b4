"""The CPU kernels a build computes with, pinned so that a build gives the same bytes on every x86-64 CPU.

The numeric libraries pick their kernels by the CPU they find, and on a CPU with AVX-512 they sum in
another order than on an AVX2-only one: a convolution in oneDNN, a matrix product in OpenBLAS (numpy's,
which projects the synthetic world's geometry, so a few edge pixels of one reference in ten came out
otherwise), a large-kernel filter in Intel IPP (OpenCV's, the motion blur). A judge trained there has other
weights and the dataset other images and labels. ``pin`` caps each at AVX2, which every x86-64 CPU of the
last decade has, before they start (``import myrmb_data`` calls it, so import it before numpy, cv2 and
torch): ATen's CPU capability, oneDNN's highest instruction set, MKL's conditional numerical
reproducibility, OpenBLAS's core type and OpenCV's IPP level (``PINNED``). A variable the user set is
left as it is; ``MYRMB_KERNELS=native`` leaves them all unset (each library's fastest kernels; a build
then records it, and its judges are cached apart). ``benchmarks/kernels.py`` prints what the pinning
costs on the CPU at hand.
"""

from __future__ import annotations

import functools
import os
import platform

from myrmb_data.core.errors import MyRMBError

# torch's ATen and oneDNN, MKL (torch's BLAS), OpenBLAS (numpy's, which renders the synthetic world's
# geometry) and Intel IPP inside OpenCV (the motion blur's large-kernel filtering), each at AVX2
PINNED = {
    "ATEN_CPU_CAPABILITY": "avx2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "MKL_CBWR": "AVX2",
    "OPENBLAS_CORETYPE": "Haswell",
    "OPENCV_IPP": "avx2",
}
# values that select the same kernels as the pinned one: OpenBLAS's Zen target runs its Haswell kernels
SAME_AS_PINNED = {"OPENBLAS_CORETYPE": ("haswell", "zen")}
MODE_VARIABLE = "MYRMB_KERNELS"  # "pinned" (the default) or "native"
MODES = ("pinned", "native")


def mode() -> str:
    value = os.environ.get(MODE_VARIABLE, "pinned").strip().lower() or "pinned"
    if value not in MODES:
        raise MyRMBError(f"${MODE_VARIABLE}={value!r}; valid: {', '.join(MODES)}")
    return value


def _x86() -> bool:
    """An x86-64 CPU with AVX2, where the pinning applies (an older one keeps its own kernels)."""
    return platform.machine().lower() in ("x86_64", "amd64") and "avx2" in cpu_flags()


def pin() -> None:
    """Set the pinning variables that are not set yet (x86-64 only; a no-op with ``MYRMB_KERNELS=native``).
    Effective only before torch computes anything: ``import myrmb_data`` first."""
    if not _x86() or os.environ.get(MODE_VARIABLE, "").strip().lower() == "native":
        return
    for name, value in PINNED.items():
        os.environ.setdefault(name, value)


@functools.lru_cache(maxsize=1)
def cpu_flags() -> tuple[str, ...]:
    """The instruction-set flags that decide which kernels run (``lscpu``'s amx / avx512_bf16 / avx512f /
    avx2), read from /proc/cpuinfo where there is one."""
    wanted = ("avx2", "avx512f", "avx512_bf16", "amx_tile", "amx_bf16")
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith("flags"):
                    have = set(line.split(":", 1)[1].split())
                    return tuple(f for f in wanted if f in have)
    except OSError:
        pass
    return ()


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def settings() -> dict:
    """What a file records about the kernels that computed it: the mode, the capability ATen actually
    uses, the three variables as this process has them, and the CPU."""
    import torch

    return {
        "mode": mode(),
        "aten_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "variables": {name: os.environ.get(name) for name in PINNED},
        "cpu": cpu_model(),
        "cpu_flags": list(cpu_flags()),
    }


def tag() -> str:
    """What the judges' cache key says of the kernels: ``pinned-avx2``, or the CPU's own (``native-AVX512``,
    ``own-...`` off x86-64 with AVX2), so that a judge trained on other kernels is never reused."""
    import torch

    if not _x86():
        return f"own-{platform.machine()}-{torch.backends.cpu.get_cpu_capability()}"
    return "pinned-avx2" if mode() == "pinned" else f"native-{torch.backends.cpu.get_cpu_capability()}"


def require_pinned() -> None:
    """Refuse to define a dataset on kernels that are not the pinned ones, e.g. when torch started
    before ``myrmb_data`` was imported and set them. A no-op off x86-64 and with ``MYRMB_KERNELS=native``."""
    if mode() == "native" or not _x86():
        return
    import torch

    found = torch.backends.cpu.get_cpu_capability()
    wrong = {
        n: os.environ.get(n)
        for n, v in PINNED.items()
        if os.environ.get(n, "").lower() not in SAME_AS_PINNED.get(n, (v.lower(),))
    }
    if found != "AVX2" or wrong:
        what = ", ".join(f"{n}={v!r}" for n, v in wrong.items()) or f"torch's CPU capability is {found}"
        raise MyRMBError(
            f"the CPU kernels are not the pinned AVX2 ones ({what}): a build would not give the published "
            f"bytes. Import myrmb_data before torch, unset those variables, or set {MODE_VARIABLE}=native "
            "to build on this CPU's own kernels (recorded in the file)"
        )
