"""bf16 autocast only where the device computes bf16 in hardware (AMX / AVX-512 BF16 CPUs, GPUs): on an
AVX2-only CPU oneDNN emulates it and a judge's training step is many times slower than in fp32. The
hardware probe is replaced here to stand for either kind of CPU; everything after it runs for real."""

import dataclasses

import numpy as np
import pytest
import torch

from myrmb_data.build import BuildConfig
from myrmb_data.core import devices, training
from myrmb_data.core.errors import MyRMBError
from myrmb_data.judges import reference as reference_policy
from myrmb_data.sources import get_source
from myrmb_data.tasks.presets import LABEL_PRECISION, get_preset


@pytest.fixture(params=[True, False], ids=["bf16-cpu", "avx2-cpu"])
def native(request, monkeypatch):
    monkeypatch.setattr(devices, "bf16_native", lambda device: request.param)
    return request.param


def test_auto_labels_in_bf16_only_where_the_cpu_has_it(native):
    assert LABEL_PRECISION == "fp32"  # the default: the same dataset on every machine
    assert BuildConfig("synthetic", get_preset("tiny")).precision == "fp32"
    cfg = BuildConfig("synthetic", get_preset("tiny"), precision="auto")  # the opt-in for speed
    assert cfg.precision == ("bf16" if native else "fp32")  # resolved once, as the file records it
    for asked in ("fp32", "bf16"):  # an explicit choice is kept
        assert BuildConfig("synthetic", get_preset("tiny"), precision=asked).precision == asked
    with pytest.raises(MyRMBError, match="unknown precision 'fp16'; valid: auto, fp32, bf16"):
        BuildConfig("synthetic", get_preset("tiny"), precision="fp16")


class LinearHead(torch.nn.Module):
    """The smallest model of the loop's kind, (head output, embedding); records each output's dtype."""

    def __init__(self):
        super().__init__()
        self.m = torch.nn.Linear(3, 1)
        self.seen: list[torch.dtype] = []

    def forward(self, batch):
        out = self.m(batch["x"])[:, 0]
        self.seen.append(out.dtype)
        return out, None


def test_the_training_loop_autocasts_only_where_the_cpu_has_bf16(native):
    trainer = training.Trainer(LinearHead(), training.Optimisation(1e-3, 0.0, bf16=True), total_steps=4)
    out = trainer.forward({"x": torch.randn(5, 3)})
    assert trainer.cfg.bf16 is native
    assert out.dtype == (torch.bfloat16 if native else torch.float32)
    fp32 = training.Trainer(LinearHead(), training.Optimisation(1e-3, 0.0, bf16=False), total_steps=4)
    assert fp32.forward({"x": torch.randn(5, 3)}).dtype == torch.float32  # never bf16 unasked


def test_a_judge_trained_in_fp32_is_cached_apart_from_a_bf16_one(native, monkeypatch):
    assert not get_preset("tiny").policy("low").bf16  # fp32 unless a build asks for bf16
    train = dataclasses.replace(get_preset("tiny").policy("low"), bf16=True)
    source = get_source("synthetic")
    assert reference_policy.training_on(train, "cpu").bf16 is native
    key = reference_policy.cache_key("low", source, 0, train)
    monkeypatch.setattr(devices, "bf16_native", lambda device: not native)
    assert reference_policy.cache_key("low", source, 0, train) != key


def test_validation_passes_run_at_the_loops_precision(native):
    """Validation and test passes (IQA training, decision runs) predict at the precision the loop
    resolved, not the preset's wish: on an AVX2-only CPU emulated-bf16 validation ran 7.9x slower than
    fp32 and was about a third of `train-iqa --preset cpu`'s time."""
    from myrmb_data.iqa.train import val_loss
    from myrmb_data.tasks.presets import get_iqa_preset

    model = LinearHead()
    trainer = training.Trainer(model, training.Optimisation(1e-3, 0.0, bf16=True), total_steps=4)
    x = torch.randn(10, 3)

    def collate(rows):
        return {"x": x[rows], "q": torch.rand(len(rows))}

    tr = get_iqa_preset("cpu", "low")
    assert tr.bf16  # the preset asks for bf16 ...
    loss = val_loss(trainer, collate, np.arange(10), tr)
    assert np.isfinite(loss) and len(model.seen) == 1
    assert model.seen[0] == (torch.bfloat16 if native else torch.float32)  # ... the hardware decides
