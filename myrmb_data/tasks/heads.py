"""A task's decision head: what the policy outputs, how it is trained, how it decides and how a decision
is scored and stored. ``TaskSpec.head`` holds one; the policy, the judge's analysis, the build's stored
decision fields and the confidence framework all ask it instead of asking which task this is.

Two kinds cover Luo et al.'s levels: ``Categorical`` (skill logits, cross-entropy, scored by accuracy) and
``TanhGaussian`` (a tanh-squashed diagonal Gaussian over an action, scored by mean absolute error).
torch is imported where a method needs it, so that reading a file's schema does not load it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LOG_STD_RANGE = (-20.0, 2.0)


@dataclass(frozen=True)
class DecisionField:
    """A stored field of the frozen policy's decision on each row (``<task>/<name>``)."""

    name: str
    dtype: np.dtype
    shape: tuple[int, ...]
    description: str


@dataclass(frozen=True)
class Categorical:
    """A choice among ``classes``: logits, cross-entropy, the most likely class; scored 1 if right.

    ``noun`` names the choice in stored fields (``policy_<noun>``) and their descriptions."""

    classes: tuple[str, ...]
    noun: str
    metric = "accuracy"
    higher_is_better = True

    @property
    def out_dim(self) -> int:
        return len(self.classes)

    @property
    def readout_dim(self) -> int:
        """Outputs of a deep-supervision readout (``policy.ViewReadouts``): the logits."""
        return len(self.classes)

    def output(self, linear, emb):
        return linear(emb)

    def nll(self, out, label):
        from torch.nn import functional as F

        return F.cross_entropy(out.float(), label.long(), reduction="none")

    def loss(self, out, label):
        return self.nll(out, label)

    def mean_loss(self, out, label):
        return self.nll(out, label)

    def decide(self, out):
        return out.argmax(1)

    def score(self, decision, label):
        return (decision == label.long()).float()

    score_field = "policy_correct"  # the stored per-sample score (``DatasetFile.decision_score``)

    @property
    def choice_field(self) -> str:
        """The stored field of the class the policy chose (``policy_skill`` at the high level)."""
        return f"policy_{self.noun}"

    @property
    def decision_fields(self) -> tuple[DecisionField, ...]:
        n = self.noun
        return (
            DecisionField(self.choice_field, np.dtype(np.int8), (), f"frozen policy's predicted {n}"),
            DecisionField(self.score_field, np.dtype(np.bool_), (), f"predicted {n} equals the expert's"),
        )

    def decision_rows(self, decision: np.ndarray, label: np.ndarray) -> dict[str, np.ndarray]:
        pred = decision.astype(np.int8)
        return {self.choice_field: pred, self.score_field: pred == label}

    def constant_guess(self, train: np.ndarray, n: int) -> np.ndarray:
        """The best input-blind decision fitted on ``train`` labels, ``n`` times: the majority class."""
        values, counts = np.unique(train, return_counts=True)
        return np.full(n, values[np.argmax(counts)])


@dataclass(frozen=True)
class TanhGaussian:
    """A tanh-squashed diagonal Gaussian over an action in [-1, 1]^d (Luo et al.'s low level; log-std
    clipped to ``LOG_STD_RANGE``); decides the squashed mean tanh(mu), scored by mean absolute error."""

    names: tuple[str, ...]  # the action's components
    metric = "mae"
    higher_is_better = False

    @property
    def dim(self) -> int:
        return len(self.names)

    @property
    def out_dim(self) -> int:
        return 2 * self.dim  # (mean, log-std) rows

    @property
    def readout_dim(self) -> int:
        """Outputs of a deep-supervision readout: the action's pre-tanh mean."""
        return self.dim

    def output(self, linear, emb):
        """(mean, log-std) rows; the log-std rows read a detached embedding: the features learn from the
        mean's error alone (``loss``), and the std is a readout fitted to the residuals."""
        import torch
        from torch.nn import functional as F

        w, b, d = linear.weight, linear.bias, self.dim
        mean = F.linear(emb, w[:d], b[:d])
        log_std = F.linear(emb.detach(), w[d:], b[d:])
        return torch.cat([mean, log_std], dim=1)

    def params(self, out):
        mean, log_std = out.float().chunk(2, dim=1)
        return mean, log_std.clamp(*LOG_STD_RANGE)

    def log_prob(self, out, action, eps: float = 1e-6):
        """log pi(a) of the squashed Gaussian, per sample; actions are clipped into (-1, 1)."""
        import torch

        mean, log_std = self.params(out)
        a = action.float().clamp(-1 + eps, 1 - eps)
        u = torch.atanh(a)
        normal = -0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
        return (normal - torch.log1p(-a.pow(2))).sum(dim=1)

    def nll(self, out, label):
        return -self.log_prob(out, label)

    def loss(self, out, label):
        """The squared error of the squashed mean plus the NLL of the std around the detached mean.

        Plain Gaussian NLL divides the mean's gradient by the predicted variance, so hard samples are
        learnt with a large std instead of a better mean (Seitzer et al., "On the pitfalls of
        heteroscedastic uncertainty estimation with probabilistic neural networks", ICLR 2022), and
        actions at the edge of [-1, 1] become atanh outliers; on the synthetic world's Route steps (300
        steps) the held-out MAE was 0.197 with NLL and 0.120 with the squared error (median action: 0.225).
        """
        import torch

        mean, log_std = out.float().chunk(2, dim=1)
        return self.mean_loss(mean, label) + self.nll(torch.cat([mean.detach(), log_std], dim=1), label)

    def mean_loss(self, out, label):
        """The squared error of a squashed mean tanh(out), per sample."""
        import torch

        return (torch.tanh(out.float()) - label.float()).pow(2).sum(1)

    def decide(self, out):
        import torch

        return torch.tanh(self.params(out)[0])

    def score(self, decision, label):
        return (decision - label.float()).abs().mean(1)

    score_field = "policy_mae"

    @property
    def decision_fields(self) -> tuple[DecisionField, ...]:
        return (
            DecisionField(
                "policy_action", np.dtype(np.float32), (self.dim,), "frozen policy's action mean tanh(mu)"
            ),
            DecisionField(
                self.score_field, np.dtype(np.float32), (), "mean absolute error of the policy's action"
            ),
        )

    def decision_rows(self, decision: np.ndarray, label: np.ndarray) -> dict[str, np.ndarray]:
        act = decision.astype(np.float32)
        return {"policy_action": act, self.score_field: np.abs(act - label).mean(1).astype(np.float32)}

    def constant_guess(self, train: np.ndarray, n: int) -> np.ndarray:
        """The per-component median action of ``train``, ``n`` times: it minimises the MAE."""
        return np.repeat(np.median(train, axis=0, keepdims=True), n, axis=0).astype(np.float64)


Head = Categorical | TanhGaussian
