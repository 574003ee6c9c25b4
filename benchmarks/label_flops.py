"""Labelling throughput against the FLOP limit of the CPU at hand: the build's label path (``run_policy``,
fp32, channels-last, on the build's label threads) over one chunk of a default build's rows, with its
FLOPs counted by torch's own counter (``torch.utils.flop_counter``), against the fp32 peak of those cores
at the kernels' vector width (AVX2: 2 FMA units x 8 lanes x 2 = 32 FLOP per cycle and core; AVX-512:
64), at the clock /proc/cpuinfo reports. With ``MYRMB_KERNELS=native`` the same run measures what the
CPU's own kernels gain (on an AVX2-only CPU: nothing to gain, the kernels are the same).

    python benchmarks/label_flops.py [--task high] [--rows 416] [--width 32] [--threads 2]
"""

from __future__ import annotations

import argparse
import os
import time

import myrmb_data  # noqa: F401  (pins the kernels before torch starts)

# isort: split
import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from myrmb_data.build import run_policy
from myrmb_data.core import kernels
from myrmb_data.judges.policy import Policy, PolicyConfig
from myrmb_data.tasks import task_spec
from myrmb_data.tasks.presets import JUDGE_WIDTH


def clock_ghz() -> float:
    """The cores' clock as /proc/cpuinfo reports it (the mean over cores), in GHz."""
    with open("/proc/cpuinfo") as fh:
        mhz = [float(line.split(":")[1]) for line in fh if line.startswith("cpu MHz")]
    return float(np.mean(mhz)) / 1000


def peak_gflops(threads: int) -> tuple[float, str]:
    capability = torch.backends.cpu.get_cpu_capability()
    per_cycle = 64 if "AVX512" in capability else 32
    return (
        threads * clock_ghz() * per_cycle,
        f"{threads} cores x {clock_ghz():.2f} GHz x {per_cycle} ({capability})",
    )


def rows_of(task: str, n: int) -> dict[str, np.ndarray]:
    """``n`` rows of the task's inputs (random images: throughput does not depend on content)."""
    rng = np.random.default_rng(0)
    spec = task_spec(task)
    out = {f"images/{v}": rng.integers(0, 256, (n, 128, 128, 3), dtype=np.uint8) for v in spec.views}
    out["z"] = rng.random(n, dtype=np.float32)
    out["history"] = rng.integers(0, 4, (n, 6)).astype(np.int8)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="high")
    ap.add_argument("--rows", type=int, default=416, help="one chunk of the default build: 16 x 26 rows")
    ap.add_argument("--width", type=int, default=JUDGE_WIDTH)
    ap.add_argument("--threads", type=int, default=2, help="the build's label threads")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.manual_seed(0)
    policy = Policy(PolicyConfig.for_task(args.task, args.width)).eval().to(memory_format=torch.channels_last)
    arrays = {k: v for k, v in rows_of(args.task, args.rows).items() if k in policy.input_keys}
    one = {k: v[:64] for k, v in arrays.items()}
    with FlopCounterMode(display=False) as counter:
        run_policy(policy, one, "fp32", threads=args.threads)
    flops_per_row = counter.get_total_flops() / 64
    run_policy(policy, arrays, "fp32", threads=args.threads)  # warm-up
    times = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        run_policy(policy, arrays, "fp32", threads=args.threads)
        times.append(time.perf_counter() - t)
    best = min(times)
    achieved = flops_per_row * args.rows / best / 1e9
    peak, how = peak_gflops(args.threads)
    print(f"cpu {kernels.cpu_model()}; flags {' '.join(kernels.cpu_flags())}; kernels {kernels.tag()}")
    print(f"label {args.task} width {args.width}: {flops_per_row / 1e9:.2f} GFLOP per row (torch's counter)")
    print(
        f"label {args.task}  ours {args.rows / best:7.1f} rows/s  {achieved:6.1f} GFLOP/s  "
        f"peak {peak:6.1f} GFLOP/s ({how})  ratio {achieved / peak:4.2f}"
    )
    print(f"threads {args.threads}; MYRMB_KERNELS={os.environ.get('MYRMB_KERNELS', 'pinned')}")


if __name__ == "__main__":
    main()
