"""The paper's confidence-based imitation learning: IQA -> confidence generator -> weighted decision loss.

- **Decision models**: Luo et al.'s architectures, the same ``policy.Policy`` as the frozen reference
  policies (optionally with the IQA model's 256-d quality embedding concatenated before the MLP:
  ``--quality-embedding``), trained on the distorted train split with loss ``mean(c * -log pi(a* | obs))``.
- **Confidence generator** g: fully-connected (256, 256, 1) from the predicted quality q^ to the mean mu
  of a Gaussian over u = logit(c), with a learned, state-independent log-std; c = sigmoid(u), with u
  clipped to [-15, 15], lies strictly inside (0, 1) for every draw. One c is sampled per sample.
- **Reward** r = -c * log p = c * NLL, with p the decision model's probability (density, for the
  low-level action) of the ground truth: hard samples reward large confidence. Rewards are normalised
  over the batch, r_norm = (r - mean) / (std + 1e-8), which is 0 for a batch of equal rewards.
  The generator's loss is REINFORCE: ``-mean(log g(u | q^) * r_norm)``.
- **Stepping**: per batch, the IQA model's outputs are fixed inputs (precomputed, no gradient); c is
  sampled and *detached*: the decision loss does not reach the generator, and the reward uses the
  decision model's NLL (detached) from the same forward pass, before either update. The decision model's
  AdamW step and the generator's AdamW step then happen together, once per batch.

Variants: ``baseline`` (c = 1, Luo et al.), ``quality`` (c = q^ clipped to [0.01, 1], the paper's "no
confidence degree generator"), ``confidence`` (the full framework). The checkpoint with the best
validation loss (unweighted NLL, the same yardstick for every variant) is kept.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from myrmb_data import __version__, checkpoints
from myrmb_data.dataset import MyRMBDataset
from myrmb_data.errors import MyRMBError
from myrmb_data.iqa.learned import IQAConfig, load_iqa, predict_rows, to_batch
from myrmb_data.policy import HIDDEN, Policy, PolicyConfig, action_mean, mlp, neg_log_likelihood
from myrmb_data.presets import DecisionTraining
from myrmb_data.seeding import rng, shuffled

VARIANTS = ("baseline", "quality", "confidence")
DECISION_FORMAT = "myrmb-decision/1"
EPS = 1e-8
Q_FLOOR = 0.01
U_MAX = 15.0  # |logit c| <= 15 keeps c strictly inside (0, 1) in float32 (sigmoid(17) rounds to 1)


class ConfidenceGenerator(nn.Module):
    """q^ -> N(mu(q^), sigma) over u = logit(c); c = sigmoid(u) in (0, 1)."""

    def __init__(self, init_log_std: float = float(np.log(0.5))) -> None:
        super().__init__()
        self.net = mlp(1)
        self.mu = nn.Linear(HIDDEN[-1], 1)
        self.log_std = nn.Parameter(torch.tensor(init_log_std))

    def forward(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu = self.mu(self.net(q.float().unsqueeze(1))).squeeze(1)
        return mu, self.log_std.clamp(-5.0, 2.0).expand_as(mu)

    def log_prob(self, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        mu, log_std = self(q)
        return torch.distributions.Normal(mu, log_std.exp()).log_prob(u)

    def sample(self, q: torch.Tensor, generator: torch.Generator | None = None):
        """(c, u): c detached in (0, 1); u the Gaussian draw whose log-probability REINFORCE uses."""
        with torch.no_grad():
            mu, log_std = self(q)
            u = (mu + log_std.exp() * torch.randn(mu.shape, generator=generator)).clamp(-U_MAX, U_MAX)
        return torch.sigmoid(u), u


def normalise_rewards(r: torch.Tensor) -> torch.Tensor:
    """(r - mean) / (std + eps) over the batch (population std); a batch of equal rewards gives 0.

    Equal rewards are detected by a std below float32 rounding of the mean (1e-6 relative): the mean of
    eight copies of 3.7 is not exactly 3.7, and (r - mean) / (std + eps) would then be about -1, not 0.
    """
    centred = r - r.mean()
    std = r.std(unbiased=False)
    if len(r) < 2 or std <= 1e-6 * float(r.abs().mean()) + EPS:
        return torch.zeros_like(r)
    return centred / (std + EPS)


def reinforce_loss(log_prob: torch.Tensor, reward: torch.Tensor) -> torch.Tensor:
    """-mean(log g(c | q^) * r_norm); the reward carries no gradient."""
    return -(log_prob * normalise_rewards(reward.detach())).mean()


def confidence_reward(c: torch.Tensor, nll: torch.Tensor) -> torch.Tensor:
    """r = -c * log p = c * NLL."""
    return c.detach() * nll.detach()


def weighted_loss(nll: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """The decision loss mean(c * -log pi(a* | obs)), c detached."""
    return (c.detach() * nll).mean()


@dataclass(frozen=True)
class DecisionConfig:
    task: str
    variant: str = "baseline"
    quality_embedding: bool = False

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise MyRMBError(f"unknown variant {self.variant!r}; valid: {', '.join(VARIANTS)}")

    @property
    def needs_iqa(self) -> bool:
        return self.variant != "baseline" or self.quality_embedding


class IQAFeatures:
    """The frozen IQA model's predicted q^ and quality embedding per file row, computed once."""

    def __init__(self, checkpoint: Path, dataset: Path, task: str) -> None:
        self.model, info, self.sha256 = load_iqa(checkpoint, task=task)
        self.cfg = IQAConfig(**info["config"])
        self.dataset = dataset
        self._q: dict[int, float] = {}
        self._emb: dict[int, np.ndarray] = {}

    def prepare(self, rows: np.ndarray, progress=None) -> None:
        todo = np.array(sorted(set(map(int, rows)) - self._q.keys()), np.int64)
        if len(todo):
            q, emb = predict_rows(
                self.model, self.cfg, self.dataset, todo, progress=progress, embeddings=True
            )
            self._q.update(zip(todo.tolist(), q.tolist()))
            self._emb.update(zip(todo.tolist(), emb))

    def get(self, rows: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        self.prepare(rows)
        q = torch.tensor([self._q[int(r)] for r in rows], dtype=torch.float32)
        return q, torch.from_numpy(np.stack([self._emb[int(r)] for r in rows]))


class SplitData:
    """One split of a task: its dataset, the file rows of its samples, and their stored q."""

    def __init__(self, dataset: Path, task: str, split: str, keys: tuple[str, ...]) -> None:
        self.ds = MyRMBDataset(dataset, task, split, keys=keys)
        self.keys = keys
        self.rows = self.ds.rows

    def batch(self, idx: np.ndarray) -> dict[str, torch.Tensor]:
        return to_batch([self.ds[int(i)] for i in idx], self.keys)


def _label_keys(task: str) -> tuple[str, ...]:
    return ("skill",) if task == "high" else ("action",)


def train_decision(
    dataset: Path,
    cfg: DecisionConfig,
    tr: DecisionTraining,
    seed: int = 0,
    iqa: IQAFeatures | None = None,
    progress=None,
    log=None,
) -> dict:
    """Train one decision model; returns its test metrics, history and best state."""
    if cfg.needs_iqa and iqa is None:
        raise MyRMBError(
            f"variant {cfg.variant!r}{' with --quality-embedding' if cfg.quality_embedding else ''} "
            "needs an IQA checkpoint (--iqa CKPT from `myrmb train-iqa`)"
        )
    pcfg = PolicyConfig.for_task(cfg.task)
    torch.manual_seed(seed)
    model = Policy(pcfg, extra_dim=HIDDEN[-1] if cfg.quality_embedding else 0).to(
        memory_format=torch.channels_last
    )
    gen = ConfidenceGenerator()
    keys = model.input_keys + _label_keys(cfg.task) + ("q",)
    train = SplitData(dataset, cfg.task, "train", keys)
    val = SplitData(dataset, cfg.task, "val", keys)
    test = SplitData(dataset, cfg.task, "test", keys)
    if min(len(train.rows), len(val.rows), len(test.rows)) == 0:
        raise MyRMBError(f"{dataset}: the {cfg.task}-level train, val and test splits must be non-empty")
    # the same validation and test subsets for every seed and variant (seed 0), so runs pair up
    vidx = np.sort(shuffled(len(val.rows), tr.val_samples, 0, "decision-val", cfg.task))
    tidx = np.sort(shuffled(len(test.rows), tr.test_samples, 0, "decision-test", cfg.task))
    epochs_idx = [
        shuffled(len(train.rows), tr.samples_per_epoch or None, seed, "decision-epoch", cfg.task, e)
        for e in range(tr.epochs)
    ]
    per_epoch = len(epochs_idx[0])
    if iqa is not None:
        needed = np.concatenate([train.rows[np.concatenate(epochs_idx)], val.rows[vidx], test.rows[tidx]])
        iqa.prepare(needed)
    steps = tr.epochs * -(-per_epoch // tr.batch)
    opt = torch.optim.AdamW(model.parameters(), lr=tr.lr, weight_decay=tr.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=tr.lr, total_steps=steps, pct_start=0.1)
    gopt = torch.optim.AdamW(gen.parameters(), lr=tr.generator_lr, weight_decay=0.0)
    noise = torch.Generator().manual_seed(int(rng(seed, "decision-noise", cfg.task).integers(1 << 62)))

    def inputs(split: SplitData, idx: np.ndarray) -> tuple[dict, torch.Tensor | None]:
        b = split.batch(idx)
        qhat = None
        if iqa is not None:
            qhat, emb = iqa.get(split.rows[idx])
            if cfg.quality_embedding:
                b["extra"] = emb
        return b, qhat

    history, best, best_state, t0 = [], float("inf"), None, time.perf_counter()
    for epoch in range(tr.epochs):
        model.train()
        stats = {"loss": 0.0, "c_mean": 0.0, "n": 0}
        order = epochs_idx[epoch]
        for a in range(0, len(order), tr.batch):
            b, qhat = inputs(train, order[a : a + tr.batch])
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=tr.bf16):
                out, _ = model(b)
            nll = neg_log_likelihood(pcfg, out, b)
            if cfg.variant == "baseline":
                c = torch.ones_like(nll)
            elif cfg.variant == "quality":
                c = qhat.clamp(Q_FLOOR, 1.0)
            else:
                c, u = gen.sample(qhat, noise)
            loss = weighted_loss(nll, c)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            if cfg.variant == "confidence":
                gloss = reinforce_loss(gen.log_prob(qhat, u), confidence_reward(c, nll))
                gopt.zero_grad(set_to_none=True)
                gloss.backward()
                gopt.step()
            stats["loss"] += float(loss.detach()) * len(nll)
            stats["c_mean"] += float(c.sum())
            stats["n"] += len(nll)
            if progress:
                progress(1)
        v = evaluate(model, pcfg, val, vidx, inputs, tr)["nll"]
        history.append(
            {
                "epoch": epoch + 1,
                "train_loss": stats["loss"] / stats["n"],
                "val_nll": v,
                "mean_confidence": stats["c_mean"] / stats["n"],
            }
        )
        if log:
            log(
                f"{cfg.task} {cfg.variant}{'+qe' if cfg.quality_embedding else ''} seed {seed} epoch "
                f"{epoch + 1}/{tr.epochs}: train {history[-1]['train_loss']:.4f} val NLL {v:.4f} "
                f"mean c {history[-1]['mean_confidence']:.3f}"
            )
        if v < best:
            best = v
            best_state = {
                "model": {k: t.detach().clone() for k, t in model.state_dict().items()},
                "generator": {k: t.detach().clone() for k, t in gen.state_dict().items()},
            }
    model.load_state_dict(best_state["model"])
    gen.load_state_dict(best_state["generator"])
    res = evaluate(model, pcfg, test, tidx, inputs, tr, per_sample=True)
    return {
        "config": asdict(cfg),
        "training": tr.to_dict(),
        "seed": seed,
        "best_val_nll": best,
        "history": history,
        "test": {k: v for k, v in res.items() if k not in ("per_sample", "q")},
        "per_sample": res["per_sample"],
        "test_q": res["q"],
        "seconds": round(time.perf_counter() - t0, 1),
        "state": best_state,
        "iqa_sha256": iqa.sha256 if iqa is not None else None,
    }


@torch.no_grad()
def evaluate(
    model, pcfg, split: SplitData, idx: np.ndarray, inputs, tr: DecisionTraining, per_sample=False
) -> dict:
    """Unweighted NLL and accuracy (high) or action MAE (low) on ``idx`` of ``split``."""
    model.eval()
    nlls, scores, qs = [], [], []
    for a in range(0, len(idx), 64):
        b, _ = inputs(split, idx[a : a + 64])
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=tr.bf16):
            out, _ = model(b)
        out = out.float()
        nlls.append(neg_log_likelihood(pcfg, out, b).numpy())
        if pcfg.task == "high":
            scores.append((out.argmax(1) == b["skill"].long()).float().numpy())
        else:
            scores.append((action_mean(out) - b["action"]).abs().mean(1).numpy())
        qs.append(b["q"].numpy())
    s = np.concatenate(scores)
    metric = "accuracy" if pcfg.task == "high" else "mae"
    out = {"nll": float(np.concatenate(nlls).mean()), metric: float(s.mean()), "n": int(len(s))}
    if per_sample:
        out["per_sample"], out["q"] = s, np.concatenate(qs)
    return out


def save_decision(path: Path, result: dict, dataset_digest: str) -> None:
    info = {k: v for k, v in result.items() if k not in ("state", "per_sample", "test_q")}
    info.update(format=DECISION_FORMAT, toolkit_version=__version__, dataset_digest=dataset_digest)
    checkpoints.save(path, info, result["state"])
