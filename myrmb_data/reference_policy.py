"""Training, saving and loading the frozen reference policies.

A checkpoint is a ``torch.save`` dict of plain types and tensors (loaded with ``weights_only=True``): the
weights, the policy config, the training config, what data it saw, its held-out score and the toolkit
version. Its SHA-256 identifies it in every dataset labelled with it.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from myrmb_data import __version__, checkpoints
from myrmb_data.errors import MyRMBError
from myrmb_data.fileio import file_sha256
from myrmb_data.policy import Policy, PolicyConfig, action_mean, neg_log_likelihood
from myrmb_data.presets import PolicyTraining
from myrmb_data.sources.base import ReferenceSource

CHECKPOINT_FORMAT = "myrmb-reference-policy/1"


def to_torch(arrays: dict[str, np.ndarray], rows=slice(None)) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.ascontiguousarray(v[rows])) for k, v in arrays.items()}


@torch.no_grad()
def evaluate(policy: Policy, arrays: dict[str, np.ndarray], batch: int = 64) -> dict[str, float]:
    """Held-out accuracy (high) or action MAE (low) of the policy's deterministic output."""
    policy.eval()
    n = len(arrays["z"])
    hits, err = 0.0, 0.0
    for a in range(0, n, batch):
        b = to_torch(arrays, slice(a, a + batch))
        out, _ = policy(b)
        if policy.cfg.task == "high":
            hits += (out.argmax(1) == b["skill"].long()).sum().item()
        else:
            err += (action_mean(out) - b["action"]).abs().mean(1).sum().item()
    return {"accuracy": hits / n} if policy.cfg.task == "high" else {"mae": err / n}


def train_reference_policy(
    task: str,
    source: ReferenceSource,
    seed: int,
    train: PolicyTraining,
    workers: int = 1,
    progress=None,
    log=None,
) -> tuple[Policy, dict]:
    """Train a policy of ``task`` on ``train.n_train`` clean samples of the source's policy stream."""
    data = source.references(task, range(train.n_train), seed, stream="policy", workers=workers).arrays
    val = source.references(task, range(train.n_val), seed, stream="policy-val", workers=workers).arrays
    torch.manual_seed(seed)
    gen = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(7, 1 if task == "high" else 2)))
    cfg = PolicyConfig.for_task(task)
    policy = Policy(cfg).to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(policy.parameters(), lr=train.lr, weight_decay=train.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=train.lr, total_steps=train.steps, pct_start=0.15)
    policy.train()
    losses = []
    for step in range(train.steps):
        rows = gen.integers(0, train.n_train, train.batch)
        batch = to_torch(data, rows)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=train.bf16):
            out, _ = policy(batch)
        loss = neg_log_likelihood(cfg, out, batch).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
        if progress:
            progress(1)
        if log and (step + 1) % max(1, train.steps // 10) == 0:
            log(f"{task} step {step + 1}/{train.steps} loss {np.mean(losses[-20:]):.4f}")
    policy.eval()
    metrics = {"final_loss": float(np.mean(losses[-20:])), **evaluate(policy, val)}
    info = {
        "format": CHECKPOINT_FORMAT,
        "toolkit_version": __version__,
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
    }
    return policy, info


def save_checkpoint(path: Path, policy: Policy, info: dict, force: bool = True) -> str:
    """Write the checkpoint atomically; returns its SHA-256."""
    return checkpoints.save(path, info, {"state_dict": policy.state_dict()}, force=force)


def load_checkpoint(path: Path, task: str | None = None) -> tuple[Policy, dict, str]:
    """Load a reference policy (never unpickling arbitrary objects); returns (policy, info, sha256)."""
    path = Path(path)
    info, payload = checkpoints.read(path, CHECKPOINT_FORMAT, "reference-policy", ("state_dict",))
    cfg = PolicyConfig(**{**info["config"], "views": tuple(info["config"]["views"])})
    if task is not None and cfg.task != task:
        raise MyRMBError(f"{path}: a {cfg.task}-level policy, but a {task}-level one is needed")
    policy = Policy(cfg)
    policy.load_state_dict(payload["state_dict"])
    policy.eval().to(memory_format=torch.channels_last)  # faster convolutions on CPU (benchmarks/embed.py)
    return policy, info, file_sha256(path)


def cache_dir() -> Path:
    root = (
        os.environ.get("MYRMB_CACHE")
        or Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "myrmb"
    )
    return Path(root) / "policies"


def cache_key(task: str, source: ReferenceSource, seed: int, train: PolicyTraining) -> str:
    desc = {
        "task": task,
        "source": source.describe(),
        "seed": seed,
        "training": asdict(train),
        "config": PolicyConfig.for_task(task).to_dict(),
        "toolkit": __version__,
    }
    return hashlib.sha256(json.dumps(desc, sort_keys=True).encode()).hexdigest()[:16]
