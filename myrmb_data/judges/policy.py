"""Luo et al.'s decision-making architectures, used as the frozen reference policies of MyRMB.

Luo, Xu, Wu, Levine, "Multi-Stage Cable Routing through Hierarchical Imitation Learning", T-RO 2024:
one ResNet-18 with GroupNorm (32 groups) per camera view, not shared, global average pooling;

- high level: the views' 512-d features averaged, z -> Dense(64), the 6-step skill history ->
  Embedding(5, 4) flattened to 24; concatenated -> MLP (256, 256) -> 4 skill logits;
- low level: the two wrist views' features concatenated, z -> Dense(64); concatenated -> MLP (256, 256)
  -> a tanh-squashed diagonal Gaussian over [vx, vy, vz, wz] (log-std clipped to [-20, 2]).

The label embedding of MyRMB is the output of the MLP's second hidden layer (256-d, after its ReLU): the
last representation before the skill or action head, so its change is the change that reaches the decision.

Two additions make the judges learn their visual cues within a CPU budget. Trained from scratch, a
ResNet-GN's pooled features barely vary from image to image at first, and through the bare MLP the
tangle that calls for Perturb is not learnt (Perturb recall 0.00 after 400-600 steps):
- a LayerNorm over the MLP's input (``Policy.norm``): Route vs Perturb from one wrist view stayed at the
  majority rate for 150 steps without it, 0.94 at step 100 with it;
- deep supervision while training (Lee et al., "Deeply-Supervised Nets", AISTATS 2015): each view's
  feature also predicts the decision through a linear readout (``ViewReadouts``), whose loss is added to
  the policy's; the readouts are dropped after training. Both together: Perturb recall 0.91 and accuracy
  0.89 at step 200 of 1,000, against 0.00 and 0.73 without them.

What the head outputs, its loss, its decision and the decision's score are the task's
(``TaskSpec.head``, ``heads``); the functions at the end of this module apply them to a batch.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn

from myrmb_data.tasks import FUSIONS, Dense, Feature, Tokens, task_spec
from myrmb_data.tasks.heads import Head
from myrmb_data.tasks.presets import MAX_WIDTH, PAPER_WIDTH, check_width  # noqa: F401  (re-exported)

Z_DIM = 64  # the learned IQA model's own z and history encoders (``iqa.learned``)
HIST_EMB = 4
HIDDEN = (256, 256)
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
        task_spec(self.task)  # a known task
        if self.fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {', '.join(FUSIONS)}, got {self.fusion!r}")
        if not isinstance(self.history, bool):
            raise ValueError(f"history must be true or false, got {self.history!r}")
        if not self.views or not all(isinstance(v, str) for v in self.views):
            raise ValueError(f"views must be camera names, got {self.views!r}")

    @classmethod
    def for_task(cls, task: str, width: int = PAPER_WIDTH) -> PolicyConfig:
        spec = task_spec(task)
        return cls(task, spec.views, spec.fusion, "history" in spec.input_names, width)

    @property
    def inputs(self) -> tuple[Feature, ...]:
        """The non-image inputs a policy of this config reads: its task's (``TaskSpec.inputs``), the
        skill history only where ``history`` (a recorded choice of the judges' configs)."""
        return tuple(f for f in task_spec(self.task).inputs if f.name != "history" or self.history)

    @property
    def input_keys(self) -> tuple[str, ...]:
        """The batch fields a policy of this config reads: its views, then its non-image inputs."""
        return tuple(f"images/{v}" for v in self.views) + tuple(f.name for f in self.inputs)

    @property
    def decision_head(self) -> Head:
        """The task's decision head: what the policy outputs and how it decides (``heads``)."""
        return task_spec(self.task).head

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


def resnet18_gn(width: int = PAPER_WIDTH) -> nn.Module:
    """ResNet-18 with GroupNorm(32) in place of BatchNorm, global average pooling, no classifier; its
    pooled feature has ``8 * width`` channels.

    At the paper's width this is torchvision's ``resnet18`` (whose initialisation the published builds'
    bytes depend on). torchvision builds no other width, so another is assembled here with the same
    layout, module names and initialisation (``NarrowResNet18``); a layer narrower than 32 channels gets
    one group per channel."""
    if width == PAPER_WIDTH:
        import torchvision  # only here: its import takes seconds (see ``BasicBlock``)

        net = torchvision.models.resnet18(weights=None, norm_layer=lambda c: GroupNorm(32, c))
        net.fc = nn.Identity()
        return net
    check_width(width)
    return NarrowResNet18(width)


class BasicBlock(nn.Module):
    """torchvision's ``resnet.BasicBlock`` (two 3x3 convolutions and a shortcut; same modules, names and
    arithmetic, ``tests/test_policy.py`` checks it against torchvision's). Written out so that a
    judge, which is narrower than the paper's width, needs no torchvision: importing it starts
    ``torch._dynamo`` and took 2.8 s of every command that trains or loads a judge."""

    def __init__(self, inplanes: int, planes: int, stride: int = 1, downsample=None, *, norm_layer) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn1 = norm_layer(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1, bias=False)
        self.bn2 = norm_layer(planes)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.bn2(self.conv2(self.relu(self.bn1(self.conv1(x)))))
        out += x if self.downsample is None else self.downsample(x)
        return self.relu(out)


class NarrowResNet18(nn.Module):
    """torchvision's ResNet-18 layout (stem, four stages of two ``BasicBlock``s, average pooling) with
    stage widths ``width * (1, 2, 4, 8)``; see ``resnet18_gn``."""

    def __init__(self, width: int) -> None:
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
                down = nn.Sequential(nn.Conv2d(inplanes, planes, 1, stride=stride, bias=False), norm(planes))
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
        if fusion not in FUSIONS:
            raise ValueError(f"fusion must be {' or '.join(FUSIONS)}, got {fusion!r}")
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


# The modules of Luo et al.'s inputs keep the names the shipped judges' state dicts use.
_MODULE_NAMES = {"z": "z_fc", "history": "hist_emb"}


def input_module_name(f: Feature) -> str:
    return _MODULE_NAMES.get(f.name, f"input_{f.name}")


def input_encoder(f: Feature) -> tuple[nn.Module, int]:
    """The layer that reads input ``f`` (``Feature.encoding``), and the width of what it gives."""
    values = int(math.prod(f.shape))
    if isinstance(f.encoding, Dense):
        return nn.Linear(values, f.encoding.dim), f.encoding.dim
    if isinstance(f.encoding, Tokens):
        return nn.Embedding(f.encoding.vocabulary, f.encoding.dim), f.encoding.dim * values
    raise ValueError(f"input {f.name!r} has no encoding")


class Policy(nn.Module):
    """A reference policy; ``forward`` returns (head output, 256-d decision embedding)."""

    def __init__(self, cfg: PolicyConfig, extra_dim: int = 0) -> None:
        super().__init__()
        self.cfg = cfg
        self.extra_dim = extra_dim  # an extra embedding concatenated before the MLP (the IQA model's)
        self.encoder = MultiViewEncoder(cfg.views, cfg.fusion, cfg.width)
        width = self.encoder.out_dim + extra_dim
        self.inputs = cfg.inputs  # read once: every batch passes them in this order
        for f in self.inputs:  # in the task's order, which is also the order of initialisation
            module, dim = input_encoder(f)
            self.add_module(input_module_name(f), module)
            width += dim
        self.norm = nn.LayerNorm(width)  # see the module docstring
        self.mlp = mlp(width)
        self.head = nn.Linear(HIDDEN[-1], cfg.decision_head.out_dim)

    @property
    def input_keys(self) -> tuple[str, ...]:
        return self.cfg.input_keys

    def views_and_features(self, batch: dict[str, torch.Tensor]) -> tuple[list[torch.Tensor], torch.Tensor]:
        """Each view's image feature, and the MLP's input: the fused view features, then each non-image
        input read by its encoder (z, and at the high level the skill history)."""
        views = self.encoder.per_view({v: batch[f"images/{v}"] for v in self.cfg.views})
        parts = [self.encoder.fuse(views)]
        for f in self.inputs:
            x, module = batch[f.name], getattr(self, input_module_name(f))
            n = len(x)
            parts.append(
                module(x.float().reshape(n, -1))
                if isinstance(f.encoding, Dense)
                else module(x.long()).reshape(n, -1)
            )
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
        """The decision head's output (skill logits, or the action Gaussian's (mean, log-std) rows)."""
        return self.cfg.decision_head.output(self.head, emb)


class ViewReadouts(nn.Module):
    """Training-time deep supervision of a policy: one linear readout of the decision (skill logits, or
    the action's pre-tanh mean) from each view's feature. ``forward`` returns ((head output, readouts),
    embedding); ``readout_loss`` is its loss. Only ``policy`` is kept after training."""

    def __init__(self, policy: Policy) -> None:
        super().__init__()
        self.policy = policy
        out = policy.cfg.decision_head.readout_dim
        self.readouts = nn.ModuleDict(
            {v: nn.Linear(policy.encoder.feature_dim, out) for v in policy.cfg.views}
        )

    def forward(self, batch: dict[str, torch.Tensor]):
        views, features = self.policy.views_and_features(batch)
        emb = self.policy.trunk(features)
        readouts = [self.readouts[v](f) for v, f in zip(self.policy.cfg.views, views)]
        return (self.policy.head_output(emb), readouts), emb


def neg_log_likelihood(cfg: PolicyConfig, out: torch.Tensor, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """Per-sample -log pi(a* | obs): cross-entropy (skills) or tanh-Gaussian NLL (actions)."""
    return cfg.decision_head.nll(out, batch[task_spec(cfg.task).label])


def decision_loss(cfg: PolicyConfig, out: torch.Tensor, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """Per-sample training loss of a policy (``Head.loss``: cross-entropy for skills; for actions the
    squared error of the squashed mean plus the NLL of the std around the detached mean)."""
    return cfg.decision_head.loss(out, batch[task_spec(cfg.task).label])


def mean_loss(cfg: PolicyConfig, out: torch.Tensor, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """Per sample, the loss of a decision without its spread (a ``ViewReadouts`` readout's)."""
    return cfg.decision_head.mean_loss(out, batch[task_spec(cfg.task).label])


def readout_loss(cfg: PolicyConfig, out, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """Mean training loss of ``ViewReadouts``' output: the policy's ``decision_loss`` plus the mean over
    views of each readout's ``mean_loss``."""
    head, readouts = out
    views = torch.stack([mean_loss(cfg, r, batch) for r in readouts]).mean(0)
    return (decision_loss(cfg, head, batch) + views).mean()


def decide(cfg: PolicyConfig, out: torch.Tensor) -> torch.Tensor:
    """The policy's deterministic decision: the most likely skill, or the squashed mean action."""
    return cfg.decision_head.decide(out)


def decision_score(cfg: PolicyConfig, decision: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """Per sample, the task's metric (``TaskSpec.metric``): 1.0 if the skill is right, else the mean
    absolute error of the action."""
    return cfg.decision_head.score(decision, label)
