"""Deep IQA methods, built from maintained implementations with weights found by ``iqa.weights``.

- LPIPS (Zhang et al., CVPR 2018): the ``lpips`` package's model; its linear layers ship with the
  package, the backbone (AlexNet, VGG16 or SqueezeNet 1.1, torchvision's ImageNet weights) is loaded from
  the verified file. Inputs in [-1, 1] (the package's ``normalize=True`` path). Range [0, inf), lower is
  better.
- DISTS (Ding et al., TPAMI 2020): ``piq``'s DISTS, with torchvision's VGG16 and piq's released alpha/beta.
  Inputs in [0, 1]. Range [0, 1], lower is better.
- CLIP-IQA+ (Wang, Chan, Loy, AAAI 2023) as pyiqa releases it: OpenAI's CLIP ResNet-50 (through
  ``open_clip``) with the learned prompt context; the score is the softmax probability of the "good"
  prompt against the "bad" one, at the image's own resolution with no positional embedding in the
  attention pool (pyiqa's ``pos_embedding=False``). Range [0, 1], higher is better.

Each full-reference scorer computes a reference image's features once and reuses them for all of its
distorted versions (``score_group``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torchvision
from torch.nn import functional as F

from myrmb_data.core.errors import require_extra
from myrmb_data.core.images import to_unit
from myrmb_data.iqa.builtins import LPIPS_NETS
from myrmb_data.iqa.weights import locate

BATCH = 64


def load_torchvision_state(key: str, weights_dir: Path | None) -> dict[str, torch.Tensor]:
    return torch.load(locate(key, weights_dir), map_location="cpu", weights_only=True)


def lpips_model(net: str = "alex", weights_dir: Path | None = None):
    """The lpips package's LPIPS v0.1 with the backbone's weights loaded from the verified file."""
    import lpips

    state = load_torchvision_state(LPIPS_NETS[net].key, weights_dir)
    model = lpips.LPIPS(net=net, pretrained=True, pnet_rand=True, verbose=False)
    # lpips cuts torchvision's `features` into slices that keep the layers' original indices as names.
    feats = {k[len("features.") :]: v for k, v in state.items() if k.startswith("features.")}
    model.net.load_state_dict({name: feats[name.split(".", 1)[1]] for name in model.net.state_dict()})
    return model.eval()


class LPIPSScorer:
    def __init__(self, net: str = "alex", weights_dir: Path | None = None, device: str = "cpu") -> None:
        import lpips

        self._lpips = lpips
        self.model = lpips_model(net, weights_dir).to(device)
        self.device = device

    @torch.inference_mode()
    def features(self, images: np.ndarray) -> list[torch.Tensor]:
        x = self.model.scaling_layer(2 * to_unit(images, self.device) - 1)
        return [self._lpips.normalize_tensor(f) for f in self.model.net.forward(x)]

    @torch.inference_mode()
    def score_group(self, ref: np.ndarray, dist: np.ndarray) -> np.ndarray:
        fr = self.features(ref[None])
        out = []
        for a in range(0, len(dist), BATCH):
            fd = self.features(dist[a : a + BATCH])
            val = sum(
                self._lpips.spatial_average(self.model.lins[k]((fd[k] - fr[k]) ** 2), keepdim=True)
                for k in range(self.model.L)
            )
            out.append(val.flatten().double().cpu().numpy())
        return np.concatenate(out)


def dists_model(weights_dir: Path | None = None):
    """piq's DISTS module, built with torchvision's VGG16 and piq's alpha/beta from the verified files."""
    import piq
    from piq import perceptual

    vgg = torchvision.models.vgg16(weights=None)
    vgg.load_state_dict(load_torchvision_state("vgg16", weights_dir))
    w = torch.load(locate("dists", weights_dir), map_location="cpu", weights_only=True)
    channels = [3, 64, 128, 256, 512, 512]
    layer_w = list(torch.split(w["alpha"], channels, dim=1)) + list(torch.split(w["beta"], channels, dim=1))
    layers = ["relu1_2", "relu2_2", "relu3_3", "relu4_3", "relu5_3"]
    # piq.DISTS.__init__ fetches its weights itself; this runs the same initialiser of its base class with
    # our verified feature extractor and weights, so forward, get_features and compute_distance are piq's.
    model = piq.DISTS.__new__(piq.DISTS)
    perceptual.ContentLoss.__init__(
        model,
        feature_extractor=vgg.features,
        layers=[perceptual.VGG16_LAYERS[n] for n in layers],
        weights=layer_w,
        replace_pooling=True,
        reduction="none",
        mean=perceptual.IMAGENET_MEAN,
        std=perceptual.IMAGENET_STD,
        normalize_features=False,
        allow_layers_weights_mismatch=True,
    )
    return model.eval()


class DISTSScorer:
    def __init__(self, weights_dir: Path | None = None, device: str = "cpu") -> None:
        self.model = dists_model(weights_dir).to(device)
        self.device = device

    @torch.inference_mode()
    def score_group(self, ref: np.ndarray, dist: np.ndarray) -> np.ndarray:
        m = self.model
        fr = m.get_features(to_unit(ref[None], self.device))
        out = []
        for a in range(0, len(dist), BATCH):
            fd = m.get_features(to_unit(dist[a : a + BATCH], self.device))
            distances = m.compute_distance(fd, fr)
            loss = torch.cat([(d * w.to(d)).mean(dim=[2, 3]) for d, w in zip(distances, m.weights)], 1).sum(1)
            out.append((1 - loss).double().cpu().numpy())
        return np.concatenate(out)


CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
CLIPIQA_N_CTX = 16
CLIPIQA_PROMPTS = ("Good photo..", "Bad photo..")  # pyiqa's init prompts; their class words sit mid-context
CLIPIQA_NAME_LEN = 3


def load_clipiqa_prompts(weights_dir: Path | None = None) -> torch.Tensor:
    """The released CLIP-IQA+ prompt context (pyiqa's file holds the tensor, or a state dict with it)."""
    ctx = torch.load(locate("clipiqa_plus_prompts", weights_dir), map_location="cpu", weights_only=True)
    if isinstance(ctx, dict):
        ctx = next(v for k, v in ctx.items() if k.endswith("ctx"))
    return ctx


class CLIPIQAPlus(torch.nn.Module):
    """CLIP-IQA+ on open_clip's RN50: learned prompt context, softmax of good vs bad."""

    def __init__(self, weights_dir: Path | None = None, prompts: torch.Tensor | None = None) -> None:
        super().__init__()
        open_clip = require_extra("open_clip", "clip", "CLIP-IQA+")

        self.clip = open_clip.create_model("RN50", pretrained=str(locate("clip_rn50", weights_dir)))
        self.clip.eval()
        ctx = prompts if prompts is not None else load_clipiqa_prompts(weights_dir)
        self.ctx = torch.nn.Parameter(ctx.float(), requires_grad=prompts is not None)
        prefix = " ".join(["X"] * CLIPIQA_N_CTX) + " "
        tokens = open_clip.tokenize([prefix + p for p in CLIPIQA_PROMPTS])
        with torch.no_grad():
            emb = self.clip.token_embedding(tokens)
        self.register_buffer("tokens", tokens, persistent=False)
        self.register_buffer("token_prefix", emb[:, :1], persistent=False)
        self.register_buffer("token_suffix", emb[:, 1 + CLIPIQA_N_CTX :], persistent=False)

    def text_features(self) -> torch.Tensor:
        ctx = self.ctx if self.ctx.dim() == 3 else self.ctx.unsqueeze(0).expand(len(CLIPIQA_PROMPTS), -1, -1)
        half = CLIPIQA_N_CTX // 2
        n = CLIPIQA_NAME_LEN
        x = torch.cat(
            [
                self.token_prefix,
                ctx[:, :half],
                self.token_suffix[:, :n],
                ctx[:, half:],
                self.token_suffix[:, n:],
            ],
            dim=1,
        )
        c = self.clip
        x = x + c.positional_embedding
        x = c.transformer(x, attn_mask=c.attn_mask)
        x = c.ln_final(x)
        x = x[torch.arange(x.shape[0]), self.tokens.argmax(dim=-1)]
        return x @ c.text_projection

    def image_features(self, x: torch.Tensor) -> torch.Tensor:
        v = self.clip.visual
        x = v.layer4(v.layer3(v.layer2(v.layer1(v.stem(x)))))
        pool = v.attnpool
        n, c, h, w = x.shape
        x = x.reshape(n, c, h * w).permute(0, 2, 1)
        x = torch.cat([x.mean(dim=1, keepdim=True), x], dim=1)  # no positional embedding (pyiqa)
        hd = c // pool.num_heads
        q, k, val = (
            proj(x).reshape(n, -1, pool.num_heads, hd).transpose(1, 2)
            for proj in (pool.q_proj, pool.k_proj, pool.v_proj)
        )
        x = F.scaled_dot_product_attention(q, k, val).transpose(1, 2).reshape(n, -1, c)
        return pool.c_proj(x)[:, 0]

    def forward(self, images01: torch.Tensor) -> torch.Tensor:
        mean = torch.tensor(CLIP_MEAN, device=images01.device).view(1, 3, 1, 1)
        std = torch.tensor(CLIP_STD, device=images01.device).view(1, 3, 1, 1)
        img = F.normalize(self.image_features((images01 - mean) / std), dim=-1)
        txt = F.normalize(self.text_features(), dim=-1)
        logits = self.clip.logit_scale.exp() * img @ txt.t()
        return logits.softmax(dim=-1)[:, 0]


class CLIPIQAScorer:
    def __init__(self, weights_dir: Path | None = None, device: str = "cpu") -> None:
        self.model = CLIPIQAPlus(weights_dir).to(device).eval()
        self.device = device

    @torch.inference_mode()
    def score(self, images: np.ndarray) -> np.ndarray:
        out = [
            self.model(to_unit(images[a : a + BATCH], self.device)).double().cpu().numpy()
            for a in range(0, len(images), BATCH)
        ]
        return np.concatenate(out) if out else np.zeros(0)


# Weight-free full-reference metrics of piq that work at 128 px: name -> (piq function, higher is better).
class PiqScorer:
    """One of piq's weight-free full-reference metrics, by its function's name (``piq.gmsd``)."""

    def __init__(self, fn: str, device: str = "cpu") -> None:
        import piq

        self.fn = getattr(piq, fn)
        self.device = device

    @torch.inference_mode()
    def score_group(self, ref: np.ndarray, dist: np.ndarray) -> np.ndarray:
        out = []
        for a in range(0, len(dist), BATCH):
            d = to_unit(dist[a : a + BATCH], self.device).double()
            r = to_unit(ref[None], self.device).double().expand_as(d)
            out.append(self.fn(d, r, data_range=1.0, reduction="none").cpu().numpy())
        return np.concatenate(out)
