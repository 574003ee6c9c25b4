"""The paper's learned IQA model, trained on MyRMB: multi-view quality regression to ``q``.

Model (``mviqa``): one ResNet-18 per view with GroupNorm(32), as in the reference policies (the same
``MultiViewEncoder``, not a copy), global average pooling; the views' 512-d features are *concatenated*
(a distortion may hit one view only, and averaging would blur which); fully-connected (256, 256, 1); MSE
to ``q``. The multi-modal variant (the paper's exploration) adds z -> Dense(64) and, for the high-level
task, the skill history -> Embedding(5, 4) flattened to 24, concatenated before the MLP.

``clipiqa+``: CLIP-IQA+ fine-tuned on MyRMB as pyiqa's recipe trains it: CLIP stays frozen and only the
prompt context is learned; a sample's score is the mean of its views' "good photo" probabilities.

A checkpoint (``torch.load(weights_only=True)``) holds the trainable weights and an ``info`` record: the
format, the model, the task, whether multi-modal, the dataset's schema version and content digest, the
training settings and the per-epoch history. Loading refuses another task, model or schema version.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from myrmb_data import __version__
from myrmb_data.core import checkpoints
from myrmb_data.core.errors import MyRMBError, setting
from myrmb_data.core.fileio import file_sha256
from myrmb_data.core.training import to_device
from myrmb_data.iqa.config import MODELS, IQAConfig  # noqa: F401  (MODELS re-exported)
from myrmb_data.judges.policy import HIDDEN, HIST_EMB, Z_DIM, MultiViewEncoder, mlp
from myrmb_data.store import SCHEMA_VERSION
from myrmb_data.store.dataset import key_name
from myrmb_data.tasks import HISTORY_LEN, SKILLS

IQA_FORMAT = "myrmb-iqa/1"


class MultiViewIQA(nn.Module):
    """``forward(batch)`` -> (predicted q (N,), 256-d quality embedding (N, 256))."""

    def __init__(self, cfg: IQAConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = MultiViewEncoder(cfg.views, "concat", cfg.width)
        width = self.encoder.out_dim
        if cfg.multimodal:
            self.z_fc = nn.Linear(1, Z_DIM)
            width += Z_DIM
            if "history" in cfg.input_keys:
                self.hist_emb = nn.Embedding(len(SKILLS) + 1, HIST_EMB)
                width += HIST_EMB * HISTORY_LEN
        self.mlp = mlp(width)
        self.head = nn.Linear(HIDDEN[-1], 1)

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        parts = [self.encoder({v: batch[f"images/{v}"] for v in self.cfg.views})]
        if self.cfg.multimodal:
            parts.append(self.z_fc(batch["z"].float().unsqueeze(1)))
            if "history" in self.cfg.input_keys:
                parts.append(self.hist_emb(batch["history"].long()).flatten(1))
        emb = self.mlp(torch.cat(parts, dim=1))
        return self.head(emb).squeeze(1), emb


class CLIPIQAFineTune(nn.Module):
    """CLIP-IQA+ over a sample's views with a trainable prompt context (CLIP itself frozen)."""

    def __init__(
        self, cfg: IQAConfig, weights_dir: Path | None = None, ctx: torch.Tensor | None = None
    ) -> None:
        super().__init__()
        from myrmb_data.iqa.deep import CLIPIQAPlus, load_clipiqa_prompts

        self.cfg = cfg
        if ctx is None:  # start from the released CLIP-IQA+ prompts, as pyiqa's fine-tuning does
            ctx = load_clipiqa_prompts(weights_dir)
        self.clip_iqa = CLIPIQAPlus(weights_dir, prompts=ctx.detach().clone().float())
        for p in self.clip_iqa.clip.parameters():
            p.requires_grad_(False)

    def train(self, mode: bool = True) -> CLIPIQAFineTune:
        super().train(mode)
        self.clip_iqa.clip.eval()  # frozen: no BatchNorm statistics updates
        return self

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        scores = []
        for v in self.cfg.views:
            x = batch[f"images/{v}"].permute(0, 3, 1, 2).float() / 255.0
            scores.append(self.clip_iqa(x))
        s = torch.stack(scores, 1)
        return s.mean(1), s  # the "embedding" of CLIP-IQA+ is its per-view scores

    def trainable_state(self) -> dict[str, torch.Tensor]:
        return {"ctx": self.clip_iqa.ctx.detach().clone()}


def build_model(cfg: IQAConfig, weights_dir: Path | None = None, state: dict | None = None) -> nn.Module:
    if cfg.model == "mviqa":
        model = MultiViewIQA(cfg).to(memory_format=torch.channels_last)
        if state is not None:
            model.load_state_dict(state)
        return model
    return CLIPIQAFineTune(cfg, weights_dir, None if state is None else state["ctx"])


def trainable_state(model: nn.Module) -> dict[str, torch.Tensor]:
    """What a checkpoint stores: all weights of mviqa; only the prompt context of clipiqa+."""
    if isinstance(model, CLIPIQAFineTune):
        return model.trainable_state()
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def save_iqa(path: Path, model: nn.Module, info: dict, force: bool = True) -> str:
    """Write an IQA checkpoint atomically; returns its SHA-256."""
    return checkpoints.save(path, info, {"state_dict": trainable_state(model)}, force=force)


def read_iqa_checkpoint(path: Path) -> tuple[dict, dict]:
    """(info, state) of an IQA checkpoint, refusing files that are not one."""
    info, payload = checkpoints.read(path, IQA_FORMAT, "IQA", ("state_dict",))
    return info, payload["state_dict"]


def load_iqa(
    path: Path,
    task: str | None = None,
    model: str | None = None,
    weights_dir: Path | None = None,
) -> tuple[nn.Module, dict, str]:
    """Load an IQA checkpoint for inference; refuses another task, model or dataset schema version."""
    info, state = read_iqa_checkpoint(path)
    cfg = checkpoints.recorded_config(path, "IQA", lambda: IQAConfig(**info["config"]))
    if task is not None and cfg.task != task:
        raise MyRMBError(f"{path}: a {cfg.task}-level IQA model, but the {task}-level task was asked for")
    if model is not None and cfg.model != model:
        raise MyRMBError(f"{path}: a {cfg.model!r} checkpoint, but model {model!r} was asked for")
    if info.get("schema_version") != SCHEMA_VERSION:
        raise MyRMBError(
            f"{path}: trained on dataset schema version {info.get('schema_version')}, "
            f"this toolkit reads schema version {SCHEMA_VERSION}; retrain with `myrmb train-iqa`"
        )
    net = checkpoints.load_weights(path, "IQA", lambda: build_model(cfg, weights_dir, state))
    return net.eval(), info, file_sha256(path)


def new_info(cfg: IQAConfig, training: dict, data: dict) -> dict:
    return {
        "format": IQA_FORMAT,
        "toolkit_version": __version__,
        "torch_version": torch.__version__,
        "schema_version": SCHEMA_VERSION,
        "config": cfg.to_dict(),
        "training": training,
        "data": data,
        "history": [],
    }


def to_batch(items: list[dict], keys: tuple[str, ...]) -> dict[str, torch.Tensor]:
    """The ``MyRMBDataset`` samples ``items`` stacked, keyed by the file paths ``keys``."""
    return {k: torch.stack([it[key_name(k)] for it in items]) for k in keys}


def load_trainable(model: nn.Module, state: dict) -> None:
    """Load what ``trainable_state`` saved back into ``model``."""
    if isinstance(model, CLIPIQAFineTune):
        with torch.no_grad():
            model.clip_iqa.ctx.copy_(state["ctx"])
    else:
        model.load_state_dict(state)


@torch.no_grad()
def predict_rows(
    model: nn.Module,
    cfg: IQAConfig,
    dataset: Path,
    rows: np.ndarray,
    batch: int = 64,
    progress=None,
    embeddings: bool = False,
):
    """Predicted q (fp32) of the given file rows of ``cfg.task`` (and, with ``embeddings``, the
    model's quality embeddings, for the confidence framework's ``--quality-embedding``), on the
    device the model is on.

    Every batch the model sees has exactly ``batch`` rows (the last one padded with copies of its last
    row): convolution kernels are chosen by the batch size and round differently (by up to 1e-6 here),
    so a row's prediction would otherwise depend on which other rows were asked for with it."""
    from myrmb_data.store.dataset import MyRMBDataset

    ds = MyRMBDataset(dataset, cfg.task, split=None, keys=cfg.input_keys)
    model.eval()
    device = next(model.parameters()).device
    out, embs = [], []
    for a in range(0, len(rows), batch):
        items = [ds[int(i)] for i in rows[a : a + batch]]
        n = len(items)
        b = to_device(to_batch(items + items[-1:] * (batch - n), cfg.input_keys), device)
        score, emb = model(b)
        out.append(score[:n].double().cpu().numpy())
        embs.append(emb[:n].float().cpu().numpy())
        if progress:
            progress(n)
    ds.close()
    scores = np.concatenate(out) if out else np.zeros(0)
    if embeddings:
        return scores, (np.concatenate(embs) if embs else np.zeros((0, HIDDEN[-1]), np.float32))
    return scores


class LearnedScorer:
    """The registry's scorer for ``--method learned``: whole samples in, predicted q out."""

    def __init__(self, checkpoint: Path | None, weights_dir: Path | None = None, device: str = "cpu") -> None:
        if checkpoint is None:
            raise MyRMBError(
                f"{setting('method', 'learned')} needs {setting('checkpoint', 'CKPT')} "
                "(from `myrmb train-iqa`)"
            )
        self.checkpoint, self.weights_dir, self.device = Path(checkpoint), weights_dir, device

    def score_samples(self, dataset: Path, task: str, rows: np.ndarray, progress=None) -> np.ndarray:
        model, info, _ = load_iqa(self.checkpoint, task, weights_dir=self.weights_dir)
        cfg = IQAConfig(**info["config"])
        return predict_rows(model.to(self.device), cfg, dataset, rows, progress=progress)


def write_predictions(
    checkpoint: Path,
    dataset: Path,
    out: Path,
    *,
    split: str | None = "test",
    include_references: bool = False,
    weights_dir: Path | None = None,
    device: str = "cpu",
    force: bool = False,
    stage=None,
) -> int:
    """``myrmb predict-iqa``: a ``sample_id,score`` CSV of the model's q^ on a split; returns the rows."""
    import pandas as pd

    from myrmb_data.core.fileio import atomic_target, check_writable
    from myrmb_data.core.progress import no_stage
    from myrmb_data.store import DatasetFile

    check_writable(out, force, [dataset, checkpoint])
    model, info, _ = load_iqa(checkpoint, weights_dir=weights_dir)
    cfg = IQAConfig(**info["config"])
    with DatasetFile(dataset) as f:
        rows = f.rows(cfg.task, split, include_references)
        ids = f.index(cfg.task)["sample_id"].to_numpy(str)[rows]
    with (stage or no_stage)(f"predict {cfg.task}", len(rows)) as step:
        scores = predict_rows(model.to(device), cfg, dataset, rows, progress=step)
    with atomic_target(out, force, [dataset, checkpoint]) as tmp:
        pd.DataFrame({"sample_id": ids, "score": scores}).to_csv(tmp, index=False, float_format="%.8g")
    return len(scores)
