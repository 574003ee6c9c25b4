"""Luo et al.'s decision-making architectures, used as the frozen reference policies of MyRMB.

Luo, Xu, Wu, Levine, "Multi-Stage Cable Routing through Hierarchical Imitation Learning", T-RO 2024:
one ResNet-18 with GroupNorm (32 groups) per camera view, not shared, global average pooling;

- high level: the views' 512-d features averaged, z -> Dense(64), the 6-step skill history ->
  Embedding(5, 4) flattened to 24; concatenated -> MLP (256, 256) -> 4 skill logits;
- low level: the two wrist views' features concatenated, z -> Dense(64); concatenated -> MLP (256, 256)
  -> a tanh-squashed diagonal Gaussian over [vx, vy, vz, wz] (log-std clipped to [-20, 2]).

The label embedding of MyRMB is the output of the MLP's second hidden layer (256-d, after its ReLU): the
last representation before the skill or action head, so its change is the change that reaches the decision.

Two additions make the judges learn their visual cues within the CPU budget (issue 18; 2-core CPU, batch
32, AdamW one-cycle to 1e-3, bf16). Trained from scratch, a ResNet-GN's pooled features barely vary from
image to image at first (per-feature std 0.07 around a mean of 0.8), and through the bare MLP the tangle
that calls for Perturb was never learnt: Perturb recall 0.00 after 400, 600 and 300-of-1,000 steps.
- A LayerNorm over the MLP's input (``Policy.norm``). Route vs Perturb from one wrist view: the bare MLP
  stayed at the majority rate for 150 steps, with the LayerNorm 0.94 at step 100 (a linear head: 0.89 at
  step 50).
- Deep supervision while training (Lee et al., "Deeply-Supervised Nets", AISTATS 2015): each view's
  feature also predicts the decision through a linear readout (``ViewReadouts``), whose loss is added to
  the policy's; the readouts are dropped after training. Both together: Perturb recall 0.91 and accuracy
  0.89 at step 200 of 1,000, where the policy without them had 0.00 and 0.73.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F

from myrmb_data.presets import PAPER_WIDTH
from myrmb_data.tasks import HISTORY_LEN, SKILLS, task_spec

Z_DIM = 64
HIST_EMB = 4
HIDDEN = (256, 256)
LOG_STD_RANGE = (-20.0, 2.0)
ACTION_DIM = 4
# Images are uint8 RGB; the encoders see (x / 255 - 0.5) / 0.25.
PIXEL_MEAN, PIXEL_STD = 0.5, 0.25


@dataclass(frozen=True)
class PolicyConfig:
    task: str
    views: tuple[str, ...]
    fusion: str  # "mean" (high level) or "concat" (low level)
    history: bool  # whether the skill history is an input
    width: int = PAPER_WIDTH  # the ResNet-18s' base width (``resnet18_gn``)

    def __post_init__(self) -> None:
        check_width(self.width)

    @classmethod
    def for_task(cls, task: str, width: int = PAPER_WIDTH) -> PolicyConfig:
        spec = task_spec(task)
        return cls(task, spec.views, spec.fusion, "history" in spec.input_names, width)

    @property
    def input_keys(self) -> tuple[str, ...]:
        """The batch fields a policy of this config reads: its views, z and (high level) the history."""
        return tuple(f"images/{v}" for v in self.views) + ("z",) + (("history",) if self.history else ())

    @property
    def categorical(self) -> bool:
        """A skill classifier (logits) rather than an action distribution (Gaussian parameters)."""
        return task_spec(self.task).head == "categorical"

    def to_dict(self) -> dict:
        return asdict(self)


class GroupNorm(nn.GroupNorm):
    """``nn.GroupNorm`` that normalises a channels-last CPU tensor in the contiguous layout when a backward
    pass may follow, and returns it channels-last again; same parameters and state dict.

    PyTorch's CPU GroupNorm backward is slow on channels-last tensors: in a high-level training step
    (batch 32, bf16 autocast, 2-core CPU) it took 33% of the time, and one (32, 64, 32, 32) layer's
    forward + backward took 9.5 ms channels-last against 6.5 ms contiguous. With the layout change a
    whole step is 1.4x faster (high level; 1.5x low; ``benchmarks/training.py``). Inference keeps the
    channels-last kernel, which is not slower there.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if (
            torch.is_grad_enabled()
            and x.device.type == "cpu"
            and x.dim() == 4
            and not x.is_contiguous()
            and x.is_contiguous(memory_format=torch.channels_last)
        ):
            return super().forward(x.contiguous()).contiguous(memory_format=torch.channels_last)
        return super().forward(x)


def check_width(width: object) -> None:
    """A ResNet-18 base width is a whole number of channels, at least 1."""
    if isinstance(width, bool) or not isinstance(width, int) or width < 1:
        raise ValueError(f"width must be a whole number >= 1, got {width!r}")


def resnet18_gn(width: int = PAPER_WIDTH) -> nn.Module:
    """ResNet-18 with GroupNorm(32) in place of BatchNorm, global average pooling, no classifier; its
    pooled feature has ``8 * width`` channels.

    At the paper's width this is torchvision's ``resnet18`` (whose initialisation the published builds'
    bytes depend on). torchvision builds no other width, so a narrower one is assembled here from its
    ``BasicBlock`` with the same layout, module names and initialisation; a layer narrower than 32
    channels gets one group per channel."""
    import torchvision  # here, not at the top: its import takes seconds that a refused command need not pay

    if width == PAPER_WIDTH:
        net = torchvision.models.resnet18(weights=None, norm_layer=lambda c: GroupNorm(32, c))
        net.fc = nn.Identity()
        return net
    check_width(width)
    return NarrowResNet18(width)


class NarrowResNet18(nn.Module):
    """torchvision's ResNet-18 layout (stem, four stages of two ``BasicBlock``s, average pooling) with
    stage widths ``width * (1, 2, 4, 8)``; see ``resnet18_gn``."""

    def __init__(self, width: int) -> None:
        from torchvision.models.resnet import BasicBlock, conv1x1

        super().__init__()

        def norm(c: int) -> GroupNorm:
            return GroupNorm(min(32, c), c)

        self.conv1 = nn.Conv2d(3, width, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = norm(width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        inplanes = width
        for i, planes in enumerate(width * m for m in (1, 2, 4, 8)):
            stride = 1 if i == 0 else 2
            down = None
            if stride != 1 or inplanes != planes:
                down = nn.Sequential(conv1x1(inplanes, planes, stride), norm(planes))
            blocks = [BasicBlock(inplanes, planes, stride, down, norm_layer=norm)]
            blocks.append(BasicBlock(planes, planes, norm_layer=norm))
            self.add_module(f"layer{i + 1}", nn.Sequential(*blocks))
            inplanes = planes
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        for m in self.modules():  # torchvision's ResNet initialisation
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.GroupNorm):
                nn.init.constant_(m.weight, 1)
                nn.init.constant_(m.bias, 0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return torch.flatten(self.avgpool(x), 1)


def images_to_input(x: torch.Tensor) -> torch.Tensor:
    """(N, H, W, 3) uint8 (or float on the same 0..255 scale) -> (N, 3, H, W) float32 normalised,
    channels-last in memory; differentiable in a float input (gradient maps)."""
    x = (x.permute(0, 3, 1, 2).float() / 255.0 - PIXEL_MEAN) / PIXEL_STD
    return x.contiguous(memory_format=torch.channels_last)


def mlp(width: int, hidden: tuple[int, ...] = HIDDEN) -> nn.Sequential:
    """Fully-connected layers with ReLU, as in Luo et al.'s heads: width -> hidden[0] -> ... -> hidden[-1]."""
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(width, h), nn.ReLU()]
        width = h
    return nn.Sequential(*layers)


class MultiViewEncoder(nn.Module):
    """One ResNet-18-GN per view, fused by mean or concatenation."""

    def __init__(self, views: tuple[str, ...], fusion: str, width: int = PAPER_WIDTH) -> None:
        super().__init__()
        if fusion not in ("mean", "concat"):
            raise ValueError(f"fusion must be mean or concat, got {fusion!r}")
        self.views, self.fusion = views, fusion
        self.nets = nn.ModuleDict({v: resnet18_gn(width) for v in views})
        self.feature_dim = 8 * width  # one view's pooled feature
        self.out_dim = self.feature_dim * (len(views) if fusion == "concat" else 1)

    def per_view(self, images: dict[str, torch.Tensor]) -> list[torch.Tensor]:
        """Each view's pooled feature (N, ``feature_dim``), in ``views`` order."""
        return [self.nets[v](images_to_input(images[v])) for v in self.views]

    def fuse(self, feats: list[torch.Tensor]) -> torch.Tensor:
        return torch.stack(feats).mean(0) if self.fusion == "mean" else torch.cat(feats, dim=1)

    def forward(self, images: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.fuse(self.per_view(images))


class Policy(nn.Module):
    """A reference policy; ``forward`` returns (head output, 256-d decision embedding)."""

    def __init__(self, cfg: PolicyConfig, extra_dim: int = 0) -> None:
        super().__init__()
        self.cfg = cfg
        self.extra_dim = extra_dim  # an extra embedding concatenated before the MLP (the IQA model's)
        self.encoder = MultiViewEncoder(cfg.views, cfg.fusion, cfg.width)
        self.z_fc = nn.Linear(1, Z_DIM)
        width = self.encoder.out_dim + Z_DIM + extra_dim
        if cfg.history:
            self.hist_emb = nn.Embedding(len(SKILLS) + 1, HIST_EMB)
            width += HIST_EMB * HISTORY_LEN
        self.norm = nn.LayerNorm(width)  # see the module docstring
        self.mlp = mlp(width)
        self.head = nn.Linear(HIDDEN[-1], len(SKILLS) if cfg.categorical else 2 * ACTION_DIM)

    @property
    def input_keys(self) -> tuple[str, ...]:
        return self.cfg.input_keys

    def views_and_features(self, batch: dict[str, torch.Tensor]) -> tuple[list[torch.Tensor], torch.Tensor]:
        """Each view's image feature, and the MLP's input: fused view features, z embedding and (high
        level) history embedding."""
        views = self.encoder.per_view({v: batch[f"images/{v}"] for v in self.cfg.views})
        parts = [self.encoder.fuse(views), self.z_fc(batch["z"].float().unsqueeze(1))]
        if self.cfg.history:
            parts.append(self.hist_emb(batch["history"].long()).flatten(1))
        if self.extra_dim:
            parts.append(batch["extra"].float())
        return views, torch.cat(parts, dim=1)

    def features(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.views_and_features(batch)[1]

    def trunk(self, features: torch.Tensor) -> torch.Tensor:
        """The 256-d decision embedding of the MLP's input."""
        return self.mlp(self.norm(features))

    def embed(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.trunk(self.features(batch))

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        emb = self.embed(batch)
        return self.head_output(emb), emb

    def head_output(self, emb: torch.Tensor) -> torch.Tensor:
        """Skill logits, or the action Gaussian's (mean, log-std) rows."""
        if self.cfg.categorical:
            return self.head(emb)
        # The log-std rows read a detached embedding: the features learn from the mean's error alone
        # (``decision_loss``), and the std is a readout fitted to the residuals.
        w, b = self.head.weight, self.head.bias
        mean = F.linear(emb, w[:ACTION_DIM], b[:ACTION_DIM])
        log_std = F.linear(emb.detach(), w[ACTION_DIM:], b[ACTION_DIM:])
        return torch.cat([mean, log_std], dim=1)


class ViewReadouts(nn.Module):
    """Training-time deep supervision of a policy: one linear readout of the decision (skill logits, or
    the action's pre-tanh mean) from each view's feature. ``forward`` returns ((head output, readouts),
    embedding); ``readout_loss`` is its loss. Only ``policy`` is kept after training."""

    def __init__(self, policy: Policy) -> None:
        super().__init__()
        self.policy = policy
        out = len(SKILLS) if policy.cfg.categorical else ACTION_DIM
        self.readouts = nn.ModuleDict(
            {v: nn.Linear(policy.encoder.feature_dim, out) for v in policy.cfg.views}
        )

    def forward(self, batch: dict[str, torch.Tensor]):
        views, features = self.policy.views_and_features(batch)
        emb = self.policy.trunk(features)
        readouts = [self.readouts[v](f) for v, f in zip(self.policy.cfg.views, views)]
        return (self.policy.head_output(emb), readouts), emb


def gaussian_params(out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    mean, log_std = out.float().chunk(2, dim=1)
    return mean, log_std.clamp(*LOG_STD_RANGE)


def tanh_gaussian_log_prob(out: torch.Tensor, action: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """log pi(a) of the tanh-squashed diagonal Gaussian, per sample; actions are clipped into (-1, 1)."""
    mean, log_std = gaussian_params(out)
    a = action.float().clamp(-1 + eps, 1 - eps)
    u = torch.atanh(a)
    normal = -0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
    return (normal - torch.log1p(-a.pow(2))).sum(dim=1)


def action_mean(out: torch.Tensor) -> torch.Tensor:
    """The squashed mean tanh(mu): the policy's deterministic action."""
    return torch.tanh(gaussian_params(out)[0])


def neg_log_likelihood(cfg: PolicyConfig, out: torch.Tensor, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """Per-sample -log pi(a* | obs): cross-entropy (skills) or tanh-Gaussian NLL (actions)."""
    label = batch[task_spec(cfg.task).label]
    if cfg.categorical:
        return F.cross_entropy(out.float(), label.long(), reduction="none")
    return -tanh_gaussian_log_prob(out, label)


def decision_loss(cfg: PolicyConfig, out: torch.Tensor, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """Per-sample training loss of a policy: cross-entropy (skills); for actions, the squared error of
    the squashed mean plus the tanh-Gaussian NLL of the std around the detached mean.

    Plain Gaussian NLL divides the mean's gradient by the predicted variance, so hard samples are
    learnt with a large std instead of a better mean (Seitzer et al., "On the pitfalls of heteroscedastic
    uncertainty estimation with probabilistic neural networks", ICLR 2022), and actions at the edge of
    [-1, 1] become atanh outliers; measured on the synthetic world's Route steps (300 steps): held-out
    MAE 0.197 with NLL, 0.120 with the squared error, against 0.225 for the median action.
    """
    if cfg.categorical:
        return neg_log_likelihood(cfg, out, batch)
    mean, log_std = out.float().chunk(2, dim=1)
    nll_of_std = neg_log_likelihood(cfg, torch.cat([mean.detach(), log_std], dim=1), batch)
    return mean_loss(cfg, mean, batch) + nll_of_std


def mean_loss(cfg: PolicyConfig, out: torch.Tensor, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """Per sample, the loss of a decision without its spread: cross-entropy of skill logits, or the
    squared error of a squashed action mean tanh(out)."""
    if cfg.categorical:
        return neg_log_likelihood(cfg, out, batch)
    return (torch.tanh(out.float()) - batch[task_spec(cfg.task).label].float()).pow(2).sum(1)


def readout_loss(cfg: PolicyConfig, out, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """Mean training loss of ``ViewReadouts``' output: the policy's ``decision_loss`` plus the mean over
    views of each readout's ``mean_loss``."""
    head, readouts = out
    views = torch.stack([mean_loss(cfg, r, batch) for r in readouts]).mean(0)
    return (decision_loss(cfg, head, batch) + views).mean()


def decide(cfg: PolicyConfig, out: torch.Tensor) -> torch.Tensor:
    """The policy's deterministic decision: the most likely skill, or the squashed mean action."""
    return out.argmax(1) if cfg.categorical else action_mean(out)


def decision_score(cfg: PolicyConfig, decision: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """Per sample, the task's metric (``TaskSpec.metric``): 1.0 if the skill is right, else the mean
    absolute error of the action."""
    if cfg.categorical:
        return (decision == label.long()).float()
    return (decision - label.float()).abs().mean(1)
