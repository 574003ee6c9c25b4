"""Training, saving and loading the frozen reference policies.

A checkpoint is a ``torch.save`` dict of plain types and tensors (loaded with ``weights_only=True``): the
weights, the policy config, the training config, what data it saw, its held-out score and the toolkit
version. Its SHA-256 identifies it in every dataset labelled with it.
"""

from __future__ import annotations

import hashlib
import json
import os
from contextlib import nullcontext
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from myrmb_data import __version__
from myrmb_data.core import checkpoints, devices, kernels
from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.fileio import check_writable, file_sha256
from myrmb_data.core.seeding import rng
from myrmb_data.core.training import Optimisation, Trainer, is_main
from myrmb_data.judges.policy import Policy, PolicyConfig, ViewReadouts, decide, decision_score, readout_loss
from myrmb_data.sources.base import ReferenceSource
from myrmb_data.tasks import task_spec
from myrmb_data.tasks.presets import PolicyTraining

# /2: the policy normalises its MLP input (``Policy.norm``), so /1 weights do not load
CHECKPOINT_FORMAT = "myrmb-reference-policy/2"
# Bumped when the training code changes a judge's numbers but not its format, so that a cached judge of
# older code is retrained, not reused (2: ``policy.GroupNorm``'s backward in the contiguous layout).
TRAINING_REVISION = 2


def to_torch(arrays: dict[str, np.ndarray], rows=slice(None)) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.ascontiguousarray(v[rows])) for k, v in arrays.items()}


@torch.no_grad()
def evaluate(policy: Policy, arrays: dict[str, np.ndarray], batch: int = 64) -> dict[str, float]:
    """The held-out decision metric of the policy's deterministic output (``TaskSpec.metric``)."""
    policy.eval()
    spec = task_spec(policy.cfg.task)
    n = len(arrays["z"])
    total = 0.0
    for a in range(0, n, batch):
        b = to_torch(arrays, slice(a, a + batch))
        out, _ = policy(b)
        total += decision_score(policy.cfg, decide(policy.cfg, out), b[spec.label]).sum().item()
    return {spec.metric: total / n}


def training_on(train: PolicyTraining, device: str) -> PolicyTraining:
    """``train`` as it runs on ``device``: bf16 autocast only where the device computes bf16 in hardware
    (the Trainer's rule), so the cache key and the checkpoint say which precision trained the judge."""
    return replace(train, bf16=train.bf16 and devices.bf16_native(device))


# CPU threads a judge trains on, whatever the machine has: oneDNN splits a convolution's gradient sums by
# thread, so the trained weights depend on the count (a tiny low-level judge: another SHA-256 on one
# thread than on two). Fixed, a judge and the dataset it labels are the same on a 2-core laptop and a
# 64-core server; ``trained_on.threads`` records it. Two: the CPU the published builds were made on.
JUDGE_THREADS = 2


def train_reference_policy(
    task: str,
    source: ReferenceSource,
    seed: int,
    train: PolicyTraining,
    *,
    workers: int = 1,
    device: str = "cpu",
    progress=None,
    log=None,
) -> tuple[Policy, dict]:
    """Train a policy of ``task`` on ``train.n_train`` clean samples of the source's policy stream:
    ``train.steps`` AdamW steps of ``train.batch`` rows drawn with replacement (one "epoch" of the
    training loop), deeply supervised through ``ViewReadouts``, then its held-out metric on
    ``train.n_val`` samples. On a CPU it trains on ``JUDGE_THREADS`` threads, with the pinned kernels
    (``kernels.require_pinned``), as a build's judges are."""
    kernels.require_pinned()
    threads = devices.torch_threads(JUDGE_THREADS) if torch.device(device).type == "cpu" else nullcontext()
    with threads:
        return _train(task, source, seed, train, workers=workers, device=device, progress=progress, log=log)


def _train(task, source, seed, train, *, workers, device, progress, log) -> tuple[Policy, dict]:
    train = training_on(train, device)
    data = source.references(task, range(train.n_train), seed, stream="policy", workers=workers).arrays
    val = source.references(task, range(train.n_val), seed, stream="policy-val", workers=workers).arrays
    torch.manual_seed(seed)
    order = rng(seed, "policy-batches", task).integers(0, train.n_train, train.steps * train.batch)
    cfg = PolicyConfig.for_task(task, train.width)
    supervised = ViewReadouts(Policy(cfg)).to(memory_format=torch.channels_last)
    opt = Optimisation(train.lr, train.weight_decay, pct_start=0.15, bf16=train.bf16)
    trainer = Trainer(supervised, opt, total_steps=train.steps, device=device)
    trainer.run_epoch(
        order,
        train.batch,
        lambda rows: to_torch(data, rows),
        lambda out, batch: readout_loss(cfg, out, batch),
        progress=progress,
        log_every=max(1, train.steps // 10),
        log=(lambda s: log(f"{task} {s}")) if log else None,
    )
    policy = supervised.policy.cpu().eval()
    losses = trainer.history.step_losses
    metrics = {"final_loss": float(np.mean(losses[-20:])), **evaluate(policy, val)}
    info = {
        "format": CHECKPOINT_FORMAT,
        "toolkit_version": __version__,
        "training_revision": TRAINING_REVISION,
        "config": cfg.to_dict(),
        "training": asdict(train),
        "data": {
            "source": source.describe(),
            "seed": seed,
            "stream": "policy",
            "n_train": train.n_train,
            "val_stream": "policy-val",
            "n_val": train.n_val,
        },
        "metrics": metrics,
        "trained_on": trainer.runs_on(),
    }
    return policy, info


def train_and_save(
    task: str,
    source: ReferenceSource,
    train: PolicyTraining,
    out: Path,
    *,
    seed: int = 0,
    workers: int = 1,
    device: str = "cpu",
    force: bool = False,
    progress=None,
) -> tuple[dict, str | None]:
    """``myrmb train-reference-policy``: train and write the checkpoint (rank 0); (info, its SHA-256)."""
    check_writable(out, force)
    policy, info = train_reference_policy(
        task, source, seed, train, workers=workers, device=device, progress=progress
    )
    return info, save_checkpoint(out, policy, info, force=True) if is_main() else None


def save_checkpoint(path: Path, policy: Policy, info: dict, force: bool = True) -> str:
    """Write the checkpoint atomically; returns its SHA-256."""
    return checkpoints.save(path, info, {"state_dict": policy.state_dict()}, force=force)


def load_checkpoint(path: Path, task: str | None = None) -> tuple[Policy, dict, str]:
    """Load a reference policy (never unpickling arbitrary objects); returns (policy, info, sha256)."""
    path = Path(path)
    info, payload = checkpoints.read(path, CHECKPOINT_FORMAT, "reference-policy", ("state_dict",))
    cfg = checkpoints.recorded_config(
        path,
        "reference-policy",
        lambda: PolicyConfig(**{**info["config"], "views": tuple(info["config"]["views"])}),
    )
    if task is not None and cfg.task != task:
        raise MyRMBError(f"{path}: a {cfg.task}-level policy, but a {task}-level one is needed")
    policy = Policy(cfg)
    checkpoints.load_weights(path, "reference-policy", lambda: policy.load_state_dict(payload["state_dict"]))
    policy.eval().to(memory_format=torch.channels_last)  # faster convolutions on CPU (benchmarks/embed.py)
    return policy, info, file_sha256(path)


def cache_dir() -> Path:
    root = (
        os.environ.get("MYRMB_CACHE")
        or Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "myrmb"
    )
    return Path(root) / "policies"


def training_description(
    task: str, source: ReferenceSource, seed: int, train: PolicyTraining, *, device: str = "cpu"
) -> dict:
    """What defines the judge a configuration trains: its task, data, seed, training and network. A
    shipped judge (``frozen``) serves every build whose description is the one it was trained from."""
    return {
        "task": task,
        "source": source.describe(),
        "seed": seed,
        "training": asdict(training_on(train, device)),
        "config": PolicyConfig.for_task(task, train.width).to_dict(),
        "format": CHECKPOINT_FORMAT,
        "training_revision": TRAINING_REVISION,
    }


def description_of(info: dict) -> dict:
    """The ``training_description`` a checkpoint's own record says it was trained from."""
    return {
        "task": info["config"]["task"],
        "source": info["data"]["source"],
        "seed": info["data"]["seed"],
        "training": info["training"],
        "config": info["config"],
        "format": info["format"],
        "training_revision": info.get("training_revision"),
    }


def description_key(desc: dict) -> str:
    return hashlib.sha256(json.dumps(desc, sort_keys=True).encode()).hexdigest()[:16]


def cache_key(
    task: str, source: ReferenceSource, seed: int, train: PolicyTraining, *, device: str = "cpu"
) -> str:
    """The cache name of the judge this configuration trains: its ``training_description`` with the
    toolkit version and the kernels (a judge trained on other kernels is another judge). It leaves out
    the CPU thread count, though that changes the trained weights (``Trainer.runs_on``), so that
    ``--shard`` builds run on other thread counts label with the one judge their shared cache holds;
    the checkpoint's ``trained_on`` (copied into the file's ``policies``) says which thread count
    trained it."""
    desc = training_description(task, source, seed, train, device=device)
    return description_key({**desc, "toolkit": __version__, "kernels": kernels.tag()})
