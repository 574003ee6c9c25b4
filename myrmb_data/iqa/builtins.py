"""The built-in IQA methods, one declaration each: what it is, which way its score runs, who made it,
and the weight files it loads with their checksums (``iqa.registry`` registers them).

The declarations are gathered here rather than in the implementation modules because listing the
methods (``myrmb methods``, the command line's choices) must not import torch, which ``iqa.deep`` and
``iqa.learned`` need at import: a method names its scorer (``Implementation``), imported when the
method is made. The implementations read their facts from here (``iqa.deep``: the LPIPS backbones).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from myrmb_data.core.errors import MyRMBError
from myrmb_data.iqa.base import LPIPS_NETS, Citation, Method, MethodOptions, WeightFile

PIQ = "https://github.com/photosynthesis-team/piq"
TORCHVISION = "https://download.pytorch.org/models"

ALEXNET = WeightFile(
    key="alexnet",
    filename="alexnet-owt-7be5be79.pth",
    cache="torch_hub",
    url=f"{TORCHVISION}/alexnet-owt-7be5be79.pth",
    sha256="7be5be79",
    description="torchvision AlexNet, ImageNet (LPIPS alex backbone)",
)
VGG16 = WeightFile(
    key="vgg16",
    filename="vgg16-397923af.pth",
    cache="torch_hub",
    url=f"{TORCHVISION}/vgg16-397923af.pth",
    sha256="397923af8e79cdbb6a7127f12361acd7a2f83e06b05044ddf496e83de57a5bf0",
    description="torchvision VGG16, ImageNet (LPIPS vgg and DISTS backbone)",
)
SQUEEZENET = WeightFile(
    key="squeezenet1_1",
    filename="squeezenet1_1-b8a52dc0.pth",
    cache="torch_hub",
    url=f"{TORCHVISION}/squeezenet1_1-b8a52dc0.pth",
    sha256="b8a52dc0",
    description="torchvision SqueezeNet 1.1, ImageNet (LPIPS squeeze backbone)",
)
# LPIPS's backbones (``--net``): the torchvision weight file each loads
LPIPS_NETS.update(alex=ALEXNET, vgg=VGG16, squeeze=SQUEEZENET)


@dataclass(frozen=True)
class Implementation:
    """A method's scorer, named by module and class and made when the method is used, so that declaring
    it imports nothing: ``Class(*args, *(opts.<o> for o in options))``."""

    module: str
    name: str
    args: tuple = ()
    options: tuple[str, ...] = ()  # the ``MethodOptions`` fields it takes, in order

    def __call__(self, opts: MethodOptions):
        cls = getattr(importlib.import_module(self.module), self.name)
        return cls(*self.args, *(getattr(opts, o) for o in self.options))


CLASSIC, DEEP = "myrmb_data.iqa.classic", "myrmb_data.iqa.deep"


def _lpips_weights(opts: MethodOptions) -> tuple[str, ...]:
    if opts.net not in LPIPS_NETS:
        raise MyRMBError(f"unknown LPIPS net {opts.net!r}; valid: {', '.join(LPIPS_NETS)}")
    return (LPIPS_NETS[opts.net].key,)


BUILTINS: tuple[Method, ...] = (
    Method(
        "psnr",
        "fr",
        higher_is_better=True,
        make=Implementation(CLASSIC, "PairScorer", ("psnr",)),
        description="peak signal-to-noise ratio over RGB, dB",
        cite=Citation(title="PSNR", authors=("(classical)",), architecture="hand-crafted (pixel MSE)"),
    ),
    Method(
        "ssim",
        "fr",
        higher_is_better=True,
        make=Implementation(CLASSIC, "PairScorer", ("ssim",)),
        description="SSIM, 11x11 Gaussian (sigma 1.5), per RGB channel, valid region",
        unit_scale=True,
        cite=Citation(
            title="SSIM",
            authors=("Z. Wang", "A. C. Bovik", "H. R. Sheikh", "E. P. Simoncelli"),
            paper="https://doi.org/10.1109/TIP.2003.819861",
            venue="IEEE TIP 2004",
            architecture="hand-crafted (structural similarity)",
        ),
    ),
    Method(
        "lpips",
        "fr",
        higher_is_better=False,
        make=Implementation(DEEP, "LPIPSScorer", options=("net", "weights_dir", "device")),
        weights=_lpips_weights,
        weight_files=tuple(LPIPS_NETS.values()),
        description="LPIPS v0.1 (lpips package), AlexNet by default",
        options=("net",),
        cite=Citation(
            title="LPIPS (alex)",
            authors=("R. Zhang", "P. Isola", "A. A. Efros", "E. Shechtman", "O. Wang"),
            paper="https://arxiv.org/abs/1801.03924",
            venue="CVPR 2018",
            architecture="AlexNet features + learned linear weights",
            code="https://github.com/richzhang/PerceptualSimilarity",
        ),
    ),
    Method(
        "dists",
        "fr",
        higher_is_better=False,
        make=Implementation(DEEP, "DISTSScorer", options=("weights_dir", "device")),
        weights=lambda o: ("vgg16", "dists"),
        weight_files=(
            VGG16,
            WeightFile(
                key="dists",
                filename="dists_weights.pt",
                cache="torch_hub",
                url="https://github.com/photosynthesis-team/piq/releases/download/v0.4.1/dists_weights.pt",
                sha256=None,
                description="DISTS alpha/beta layer weights, as piq releases them",
                tensors=(("alpha", (1, 1475, 1, 1)), ("beta", (1, 1475, 1, 1))),  # VGG16's channels + RGB
            ),
        ),
        description="DISTS (piq)",
        cite=Citation(
            title="DISTS",
            authors=("K. Ding", "K. Ma", "S. Wang", "E. P. Simoncelli"),
            paper="https://arxiv.org/abs/2004.07728",
            venue="IEEE TPAMI 2022",
            architecture="VGG16 features + learned structure/texture weights",
            code=PIQ,
        ),
    ),
    Method(
        "clipiqa+",
        "nr",
        higher_is_better=True,
        make=Implementation(DEEP, "CLIPIQAScorer", options=("weights_dir", "device")),
        weights=lambda o: ("clip_rn50", "clipiqa_plus_prompts"),
        weight_files=(
            WeightFile(
                key="clip_rn50",
                filename="RN50.pt",
                cache="clip",
                url="https://openaipublic.azureedge.net/clip/models/"
                "afeb0e10f9e5a86da6080e35cf09123aca3b358a0c3e3b6c78a7b63bc04b6762/RN50.pt",
                sha256="afeb0e10f9e5a86da6080e35cf09123aca3b358a0c3e3b6c78a7b63bc04b6762",
                description="OpenAI CLIP ResNet-50 (CLIP-IQA+ backbone)",
            ),
            WeightFile(
                key="clipiqa_plus_prompts",
                filename="CLIP-IQA+_learned_prompts-603f3273.pth",
                cache="pyiqa",
                url="https://github.com/chaofengc/IQA-PyTorch/releases/download/v0.1-weights/"
                "CLIP-IQA+_learned_prompts-603f3273.pth",
                sha256="603f3273",
                description="CLIP-IQA+ learned prompt context, as pyiqa releases it",
            ),
        ),
        description="CLIP-IQA+ (RN50, pyiqa's prompts)",
        requires=("open_clip", "clip"),
        unit_scale=True,
        cite=Citation(
            title="CLIP-IQA+",
            authors=("J. Wang", "K. C. K. Chan", "C. C. Loy"),
            paper="https://arxiv.org/abs/2207.12396",
            venue="AAAI 2023",
            architecture="CLIP ResNet-50 + learned prompts",
            code="https://github.com/IceClear/CLIP-IQA",
        ),
    ),
    Method(
        "learned",
        "nr",
        higher_is_better=True,
        make=Implementation(
            "myrmb_data.iqa.learned", "LearnedScorer", options=("checkpoint", "weights_dir", "device")
        ),
        description="a model trained by `myrmb train-iqa` (mviqa or fine-tuned clipiqa+), --checkpoint",
        scope="sample",
        unit_scale=True,
        checkpoint=True,
        cite=Citation(
            title="MyRMB multi-view IQA",
            authors=("MyRMB toolkit",),
            architecture="ResNet-18 (GroupNorm) per view, features concatenated, MLP",
        ),
    ),
    # piq's weight-free full-reference metrics (extra baselines). FSIM and HaarPSI are similarities
    # bounded by 1 (on the labels' scale); VIF exceeds 1 on contrast gains; GMSD is a deviation.
    Method(
        "gmsd",
        "fr",
        higher_is_better=False,
        make=Implementation(DEEP, "PiqScorer", ("gmsd",), options=("device",)),
        description="piq.gmsd (extra baseline)",
        cite=Citation(
            title="GMSD (piq)",
            authors=("W. Xue", "L. Zhang", "X. Mou", "A. C. Bovik"),
            paper="https://doi.org/10.1109/TIP.2013.2293423",
            venue="IEEE TIP 2014",
            architecture="hand-crafted (gradient magnitude similarity deviation)",
            code=PIQ,
        ),
    ),
    Method(
        "vif",
        "fr",
        higher_is_better=True,
        make=Implementation(DEEP, "PiqScorer", ("vif_p",), options=("device",)),
        description="piq.vif_p (extra baseline)",
        cite=Citation(
            title="VIF (piq)",
            authors=("H. R. Sheikh", "A. C. Bovik"),
            paper="https://doi.org/10.1109/TIP.2005.859378",
            venue="IEEE TIP 2006",
            architecture="hand-crafted (visual information fidelity)",
            code=PIQ,
        ),
    ),
    Method(
        "fsim",
        "fr",
        higher_is_better=True,
        make=Implementation(DEEP, "PiqScorer", ("fsim",), options=("device",)),
        description="piq.fsim (extra baseline)",
        unit_scale=True,
        cite=Citation(
            title="FSIM (piq)",
            authors=("L. Zhang", "L. Zhang", "X. Mou", "D. Zhang"),
            paper="https://doi.org/10.1109/TIP.2011.2109730",
            venue="IEEE TIP 2011",
            architecture="hand-crafted (feature similarity)",
            code=PIQ,
        ),
    ),
    Method(
        "haarpsi",
        "fr",
        higher_is_better=True,
        make=Implementation(DEEP, "PiqScorer", ("haarpsi",), options=("device",)),
        description="piq.haarpsi (extra baseline)",
        unit_scale=True,
        cite=Citation(
            title="HaarPSI (piq)",
            authors=("R. Reisenhofer", "S. Bosse", "G. Kutyniok", "T. Wiegand"),
            paper="https://doi.org/10.1016/j.image.2017.11.001",
            venue="Signal Processing: Image Communication 2018",
            architecture="hand-crafted (Haar wavelet similarity)",
            code=PIQ,
        ),
    ),
)
