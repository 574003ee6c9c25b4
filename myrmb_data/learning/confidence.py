"""The paper's confidence-based imitation learning: IQA -> confidence generator -> weighted decision loss.

- **Decision models**: Luo et al.'s architectures, the same ``policy.Policy`` as the frozen reference
  policies (optionally with the IQA model's 256-d quality embedding concatenated before the MLP:
  ``--quality-embedding``), trained on the distorted train split with loss ``mean(c * l)``, l the
  per-sample decision loss ``policy.decision_loss`` (the paper's -log pi(a* | obs): cross-entropy for
  skills; for actions the mean's squared error plus the std's NLL, as the reference policies train).
- **Confidence generator** g: fully-connected (256, 256, 1) from the predicted quality q^ to the mean mu
  of a Gaussian over u = logit(c), with a learned, state-independent log-std; c = sigmoid(u), with u
  clipped to [-15, 15], lies strictly inside (0, 1) for every draw. One c is sampled per sample.
- **Reward** r = c * l (the paper's -c * log p): hard samples reward large confidence. Rewards are normalised
  over the batch, r_norm = (r - mean) / (std + 1e-8), which is 0 for a batch of equal rewards.
  The generator's loss is REINFORCE: ``-mean(log g(u | q^) * r_norm)``.
- **Stepping**: per batch, the IQA model's outputs are fixed inputs (precomputed, no gradient); c is
  sampled and *detached*: the decision loss does not reach the generator, and the reward uses the
  decision model's loss (detached) from the same forward pass, before either update. The decision model's
  AdamW step and the generator's AdamW step then happen together, once per batch.

Variants: ``baseline`` (c = 1, Luo et al.), ``quality`` (c = q^ clipped to [0.01, 1], the paper's "no
confidence degree generator"), ``confidence`` (the full framework). The checkpoint with the best
validation loss (the unweighted decision loss, the same yardstick for every variant) is kept; the
test NLL is reported beside the decision metric.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch import nn

from myrmb_data import __version__
from myrmb_data.core import checkpoints
from myrmb_data.core.errors import MyRMBError, setting
from myrmb_data.core.fileio import check_writable
from myrmb_data.core.seeding import rng, shuffled
from myrmb_data.core.training import Optimisation, Trainer, average_gradients, is_main
from myrmb_data.iqa.learned import IQAConfig, load_iqa, predict_rows, to_batch
from myrmb_data.judges.policy import (
    HIDDEN,
    Policy,
    PolicyConfig,
    decide,
    decision_loss,
    decision_score,
    mlp,
    neg_log_likelihood,
)
from myrmb_data.learning.config import VARIANTS, DecisionConfig  # noqa: F401  (re-exported)
from myrmb_data.store import DatasetFile, dataset_digest
from myrmb_data.store.dataset import MyRMBDataset
from myrmb_data.tasks import task_spec
from myrmb_data.tasks.presets import DecisionTraining

DECISION_FORMAT = "myrmb-decision/2"  # /2: the policy normalises its MLP input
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
            z = torch.randn(mu.shape, generator=generator).to(mu.device)  # the seeded CPU stream
            u = (mu + log_std.exp() * z).clamp(-U_MAX, U_MAX)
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


def confidence_reward(c: torch.Tensor, loss: torch.Tensor) -> torch.Tensor:
    """r = c * l, l the per-sample decision loss (``policy.decision_loss``; the paper's -log p)."""
    return c.detach() * loss.detach()


def weighted_loss(loss: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """The weighted decision loss mean(c * l), c detached."""
    return (c.detach() * loss).mean()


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


class ConfidenceStep:
    """The framework's part of a training step: the per-sample confidence c of the variant (1, q^, or
    a draw of the generator), and for ``confidence`` the generator's REINFORCE update, which runs after
    the decision model's (``after_step``) on that step's detached c, u and loss."""

    def __init__(self, cfg: DecisionConfig, pcfg: PolicyConfig, tr: DecisionTraining, seed: int) -> None:
        self.cfg, self.pcfg = cfg, pcfg
        self.gen = ConfidenceGenerator()
        self.opt = torch.optim.AdamW(self.gen.parameters(), lr=tr.generator_lr, weight_decay=0.0)
        self.noise = torch.Generator().manual_seed(
            int(rng(seed, "decision-noise", cfg.task).integers(1 << 62))
        )
        self.last: dict = {}

    def loss(self, out: torch.Tensor, b: dict) -> tuple[torch.Tensor, dict]:
        loss = decision_loss(self.pcfg, out, b)
        if self.cfg.variant == "baseline":
            c = torch.ones_like(loss)
        elif self.cfg.variant == "quality":
            c = b["qhat"].clamp(Q_FLOOR, 1.0)
        else:
            c, self.last["u"] = self.gen.sample(b["qhat"], self.noise)
        self.last.update(c=c, loss=loss, qhat=b.get("qhat"))
        return weighted_loss(loss, c), {"mean_confidence": float(c.sum())}

    def after_step(self) -> None:
        if self.cfg.variant != "confidence":
            return
        s = self.last
        gloss = reinforce_loss(self.gen.log_prob(s["qhat"], s["u"]), confidence_reward(s["c"], s["loss"]))
        self.opt.zero_grad(set_to_none=True)
        gloss.backward()
        average_gradients(self.gen)  # under torchrun; the decision model's are DDP's
        self.opt.step()


def fixed_test_subset(n_test: int, tr: DecisionTraining, task: str) -> np.ndarray:
    """Positions in the test split of the fixed subset every decision run is scored on (seed 0 for
    every seed and variant, so runs pair up)."""
    return np.sort(shuffled(n_test, tr.test_samples, 0, "decision-test", task))


def constant_baseline(dataset: Path, task: str, tr: DecisionTraining) -> float:
    """The decision metric, on the runs' test subset, of the best input-blind predictor fitted on the
    train split: the majority skill (accuracy) or the per-component median action (it minimises the
    MAE). A decision model that does not beat it has learnt nothing from its inputs."""
    pcfg, label = PolicyConfig.for_task(task), task_spec(task).label
    with DatasetFile(dataset) as f:
        train = f.column(task, label, f.rows(task, "train"))
        test_rows = f.rows(task, "test")
        truth = f.column(task, label, test_rows[fixed_test_subset(len(test_rows), tr, task)])
    guess = pcfg.decision_head.constant_guess(train, len(truth))
    truth = torch.from_numpy(truth.astype(np.float64))
    return float(decision_score(pcfg, torch.from_numpy(guess), truth).mean())


class DecisionData:
    """The splits of a decision run: seeded epoch orders of the train split, and the fixed validation
    and test subsets (seed 0 for every seed and variant, so runs pair up); batches carry the IQA
    model's q^ (and embedding) where the variant needs them."""

    def __init__(self, dataset: Path, cfg: DecisionConfig, tr: DecisionTraining, seed: int, iqa) -> None:
        keys = PolicyConfig.for_task(cfg.task).input_keys + (task_spec(cfg.task).label, "q")
        self.train, self.val, self.test = (
            SplitData(dataset, cfg.task, s, keys) for s in ("train", "val", "test")
        )
        if min(len(self.train.rows), len(self.val.rows), len(self.test.rows)) == 0:
            raise MyRMBError(f"{dataset}: the {cfg.task}-level train, val and test splits must be non-empty")
        self.vidx = np.sort(shuffled(len(self.val.rows), tr.val_samples, 0, "decision-val", cfg.task))
        self.tidx = fixed_test_subset(len(self.test.rows), tr, cfg.task)
        self.epochs = [
            shuffled(len(self.train.rows), tr.samples_per_epoch or None, seed, "decision-epoch", cfg.task, e)
            for e in range(tr.epochs)
        ]
        self.iqa, self.embedding = iqa, cfg.quality_embedding
        if iqa is not None:
            orders = self.train.rows[np.concatenate(self.epochs)]
            iqa.prepare(np.concatenate([orders, self.val.rows[self.vidx], self.test.rows[self.tidx]]))

    def collate(self, split: SplitData):
        def rows_to_batch(idx: np.ndarray) -> dict:
            b = split.batch(idx)
            if self.iqa is not None:
                b["qhat"], emb = self.iqa.get(split.rows[idx])
                if self.embedding:
                    b["extra"] = emb
            return b

        return rows_to_batch


def _copy(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: t.detach().cpu().clone() for k, t in module.state_dict().items()}


def _decision_record(cfg, tr, trainer, seed: int, res: dict, best_state: dict, iqa, t0: float) -> dict:
    """What ``train_decision`` returns: the run's settings, history, test metrics and best state."""
    kept = ("epoch", "train_loss", "val_loss", "mean_confidence")
    return {
        "config": asdict(cfg),
        "training": tr.to_dict(),
        "trained_on": trainer.runs_on(),
        "seed": seed,
        "best_val_loss": trainer.history.best,
        "history": [{k: r[k] for k in kept} for r in trainer.history.epochs],
        "test": {k: v for k, v in res.items() if k not in ("per_sample", "q")},
        "per_sample": res["per_sample"],
        "test_q": res["q"],
        "seconds": round(time.perf_counter() - t0, 1),
        "state": best_state,
        "iqa_sha256": iqa.sha256 if iqa is not None else None,
    }


def train_decision(
    dataset: Path,
    cfg: DecisionConfig,
    tr: DecisionTraining,
    *,
    seed: int = 0,
    iqa: IQAFeatures | None = None,
    device: str = "cpu",
    progress=None,
    log=None,
) -> dict:
    """Train one decision model; returns its test metrics, history and best state."""
    with_embedding = f" with {setting('quality_embedding', True)}" if cfg.quality_embedding else ""
    if cfg.needs_iqa and iqa is None:
        raise MyRMBError(
            f"variant {cfg.variant!r}{with_embedding} "
            f"needs an IQA checkpoint ({setting('iqa', 'CKPT')} from `myrmb train-iqa`)"
        )
    pcfg = PolicyConfig.for_task(cfg.task, tr.width)
    torch.manual_seed(seed)
    model = Policy(pcfg, extra_dim=HIDDEN[-1] if cfg.quality_embedding else 0).to(
        memory_format=torch.channels_last
    )
    step = ConfidenceStep(cfg, pcfg, tr, seed)  # the generator's initial weights follow the model's
    data = DecisionData(dataset, cfg, tr, seed, iqa)
    opt = Optimisation(tr.lr, tr.weight_decay, pct_start=0.1, bf16=tr.bf16)
    steps = tr.epochs * -(-len(data.epochs[0]) // tr.batch)
    trainer = Trainer(model, opt, total_steps=steps, device=device)
    step.gen.to(trainer.device)
    best_state, t0 = None, time.perf_counter()
    name = f"{cfg.task} {cfg.variant}{'+qe' if cfg.quality_embedding else ''} seed {seed}"
    for epoch, order in enumerate(data.epochs):
        started = time.perf_counter()
        train_batches = data.collate(data.train)
        means = trainer.run_epoch(
            order, tr.batch, train_batches, step.loss, after_step=step.after_step, progress=progress
        )
        v = evaluate(trainer, pcfg, data.collate(data.val), data.vidx, tr)["loss"]
        record = {"train_loss": means["loss"], "val_loss": v, "mean_confidence": means["mean_confidence"]}
        if trainer.end_epoch(record, v, started):
            best_state = {"model": _copy(model), "generator": _copy(step.gen)}
        if log:
            log(
                f"{name} epoch {epoch + 1}/{tr.epochs}: train {record['train_loss']:.4f} val loss {v:.4f} "
                f"mean c {record['mean_confidence']:.3f}"
            )
    model.load_state_dict(best_state["model"])
    step.gen.load_state_dict(best_state["generator"])
    res = evaluate(trainer, pcfg, data.collate(data.test), data.tidx, tr, per_sample=True)
    return _decision_record(cfg, tr, trainer, seed, res, best_state, iqa, t0)


@torch.no_grad()
def evaluate(
    trainer: Trainer, pcfg, collate, idx: np.ndarray, tr: DecisionTraining, per_sample=False
) -> dict:
    """Unweighted decision loss, NLL and the task's decision metric (accuracy or action MAE) on ``idx``."""
    spec = task_spec(pcfg.task)
    losses, nlls, scores, qs = [], [], [], []
    for out, b in trainer.predict(idx, collate):
        losses.append(decision_loss(pcfg, out, b).numpy())
        nlls.append(neg_log_likelihood(pcfg, out, b).numpy())
        scores.append(decision_score(pcfg, decide(pcfg, out), b[spec.label]).numpy())
        qs.append(b["q"].numpy())
    s = np.concatenate(scores)
    out = {
        "loss": float(np.concatenate(losses).mean()),
        "nll": float(np.concatenate(nlls).mean()),
        spec.metric: float(s.mean()),
        "n": int(len(s)),
    }
    if per_sample:
        out["per_sample"], out["q"] = s, np.concatenate(qs)
    return out


def save_decision(path: Path, result: dict, dataset_digest: str) -> None:
    info = {k: v for k, v in result.items() if k not in ("state", "per_sample", "test_q")}
    info.update(format=DECISION_FORMAT, toolkit_version=__version__, dataset_digest=dataset_digest)
    checkpoints.save(path, info, result["state"])


def train_policy(
    dataset: Path,
    cfg: DecisionConfig,
    tr: DecisionTraining,
    out: Path,
    *,
    seed: int = 0,
    iqa_checkpoint: Path | None = None,
    device: str = "cpu",
    force: bool = False,
    progress=None,
    log=None,
) -> dict:
    """``myrmb train-policy``: train one decision model and write its checkpoint (rank 0 only)."""
    check_writable(out, force, [dataset, iqa_checkpoint])
    digest = dataset_digest(dataset)
    features = IQAFeatures(iqa_checkpoint, dataset, cfg.task) if iqa_checkpoint is not None else None
    res = train_decision(dataset, cfg, tr, seed=seed, iqa=features, device=device, progress=progress, log=log)
    if is_main():
        save_decision(out, res, digest)
    return res
