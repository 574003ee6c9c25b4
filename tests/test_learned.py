"""The learned IQA model: architecture, training with resume, checkpoints, predictions, gradient maps."""

import json

import numpy as np
import pandas as pd
import pytest
import torch

from myrmb_data.core import devices
from myrmb_data.core.errors import MyRMBError
from myrmb_data.iqa.learned import IQAConfig, MultiViewIQA, load_iqa, predict_rows, read_iqa_checkpoint
from myrmb_data.iqa.train import best_so_far, side_files, train_iqa
from myrmb_data.tasks.presets import IQATraining, get_iqa_preset


def _batch(task: str, n: int = 2, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    views = ("side", "wrist45", "wrist225") if task == "high" else ("wrist45", "wrist225")
    b = {
        f"images/{v}": torch.randint(0, 256, (n, 128, 128, 3), generator=g, dtype=torch.uint8) for v in views
    }
    b["z"] = torch.rand(n, generator=g)
    b["history"] = torch.randint(0, 5, (n, 6), generator=g)
    return b


@pytest.mark.parametrize("task", ["high", "low"])
def test_model_inputs_follow_the_variant(task):
    torch.manual_seed(0)
    b = _batch(task)
    for multimodal in (False, True):
        model = MultiViewIQA(IQAConfig(task, multimodal=multimodal)).eval()
        with torch.no_grad():
            score, emb = model(b)
            moved, _ = model({**b, "z": b["z"] + 0.5})
        assert score.shape == (2,) and emb.shape == (2, 256)
        # one ResNet-18-GN per view, features concatenated
        assert set(model.encoder.nets) == set(IQAConfig(task).views)
        assert model.encoder.out_dim == 512 * len(model.encoder.nets)
        assert isinstance(model.encoder.nets[IQAConfig(task).views[0]].bn1, torch.nn.GroupNorm)
        # image-only ignores z; the multi-modal variant reads it
        assert torch.equal(score, moved) != multimodal
    assert IQAConfig("high", multimodal=True).input_keys[-2:] == ("z", "history")
    assert IQAConfig("low", multimodal=True).input_keys[-1] == "z"


@pytest.mark.slow
def test_interrupted_training_resumes_to_the_same_result(tiny_build, tmp_path):
    path, _ = tiny_build
    cfg, tr = IQAConfig("low"), get_iqa_preset("tiny", "low")
    whole = train_iqa(path, cfg, tr, tmp_path / "whole.pt", seed=3)
    # the record says what computed it: the preset asks for bf16, this CPU decides
    precision = "bf16" if tr.bf16 and devices.bf16_native("cpu") else "fp32"
    assert whole["trained_on"] == {
        "device": "cpu",
        "precision": precision,
        "processes": 1,
        "threads": torch.get_num_threads(),
        "kernels": torch.backends.cpu.get_cpu_capability(),
    }

    class Killed(Exception):
        pass

    def kill_after_first(epoch):
        if epoch == 1:
            raise Killed

    out = tmp_path / "cut.pt"
    with pytest.raises(Killed):
        train_iqa(path, cfg, tr, out, seed=3, on_epoch=kill_after_first)
    state, csv = side_files(out)
    assert state.is_file() and best_so_far(out).is_file() and len(pd.read_csv(csv)) == 1
    assert not out.exists(), "a run publishes its checkpoint only when it is complete"
    assert not list(tmp_path.glob("*.partial")) and not list(tmp_path.glob(".*.partial"))
    with pytest.raises(MyRMBError, match="pass resume=True"):
        train_iqa(path, cfg, tr, out, seed=3)
    with pytest.raises(MyRMBError, match="different training"):
        train_iqa(path, cfg, IQATraining(4, 8, 1e-3, 0, 24, 16, width=tr.width), out, seed=3, resume=True)
    link = tmp_path / "same-build.h5"  # the same build by another path: the digest says it is the same
    link.symlink_to(path)
    resumed = train_iqa(link, cfg, tr, out, seed=3, resume=True)

    assert resumed["best_val_loss"] == whole["best_val_loss"]
    assert [h["val_loss"] for h in resumed["history"]] == [h["val_loss"] for h in whole["history"]]
    a, b = (torch.load(p, weights_only=True)["state_dict"] for p in (tmp_path / "whole.pt", out))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not state.exists() and not best_so_far(out).exists() and len(pd.read_csv(csv)) == tr.epochs
    # the resumed run's log reads as the whole run's: the same columns, in the same order
    assert list(pd.read_csv(csv).columns) == list(pd.read_csv(side_files(tmp_path / "whole.pt")[1]).columns)
    with pytest.raises(MyRMBError, match="nothing to resume"):
        train_iqa(path, cfg, tr, out, seed=3, resume=True)


@pytest.fixture(scope="module")
def high_ckpt(tiny_build, tmp_path_factory):
    path, _ = tiny_build
    out = tmp_path_factory.mktemp("iqa") / "high.pt"
    train_iqa(path, IQAConfig("high", multimodal=True), get_iqa_preset("tiny", "high"), out, seed=0)
    return out


def test_wrong_checkpoints_are_refused(high_ckpt, tmp_path, tiny_build, run_cli):
    with pytest.raises(MyRMBError, match="a high-level IQA model, but the low-level"):
        load_iqa(high_ckpt, task="low")
    with pytest.raises(MyRMBError, match="'mviqa' checkpoint, but model 'clipiqa\\+'"):
        load_iqa(high_ckpt, model="clipiqa+")
    payload = torch.load(high_ckpt, weights_only=True)
    info = json.loads(payload["info_json"])
    info["schema_version"] = 0
    payload["info_json"] = json.dumps(info)
    old = tmp_path / "old.pt"
    torch.save(payload, old)
    with pytest.raises(MyRMBError, match="schema version 0, this toolkit reads schema version 1"):
        load_iqa(old)
    info["schema_version"], info["config"]["task"] = 1, "low"  # high-level weights under a low config
    payload["info_json"] = json.dumps(info)
    torch.save(payload, old)
    with pytest.raises(MyRMBError, match="old.pt: its weights do not fit this toolkit's IQA model"):
        load_iqa(old)
    # the tiny preset trains a width-16 network; its checkpoint records the width it loads with
    assert info["config"]["width"] == get_iqa_preset("tiny", "high").width == 16
    assert load_iqa(high_ckpt)[0].encoder.feature_dim == 128
    info["config"]["task"], info["config"]["width"] = "high", 64  # narrow weights under the paper's width
    payload["info_json"] = json.dumps(info)
    torch.save(payload, old)
    with pytest.raises(MyRMBError, match="old.pt: its weights do not fit this toolkit's IQA model"):
        load_iqa(old)
    for field, value, why in (("width", -1, "width must be"), ("model", "vgg", "unknown IQA model 'vgg'")):
        info["config"][field] = value
        payload["info_json"] = json.dumps(info)
        torch.save(payload, old)
        with pytest.raises(MyRMBError, match=f"old.pt: its recorded IQA model is not one .*{why}"):
            load_iqa(old)
        info["config"] = {"task": "high", "multimodal": True, "model": "mviqa", "width": 16}
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    code, _, err = run_cli("predict-iqa", junk, "--dataset", tiny_build[0], "--out", tmp_path / "p.csv")
    assert code == 2 and "not a MyRMB IQA checkpoint" in err and not (tmp_path / "p.csv").exists()
    code, _, err = run_cli(
        "eval-iqa",
        "--method",
        "learned",
        "--dataset",
        tiny_build[0],
        "--task",
        "low",
        "--checkpoint",
        high_ckpt,
    )
    assert code == 2 and "needs --checkpoint of a low-level IQA model" in err


@pytest.mark.slow
def test_predictions_and_learned_method_agree(high_ckpt, tiny_build, tmp_path, run_cli):
    path, _ = tiny_build
    preds = tmp_path / "preds.csv"
    code, out, err = run_cli("predict-iqa", high_ckpt, "--dataset", path, "--out", preds)
    assert code == 0, err
    df = pd.read_csv(preds)
    assert list(df.columns) == ["sample_id", "score"] and len(df) == 2 * 25  # 2 test references x 25
    assert df["score"].std() > 0
    code, a, err = run_cli("eval-iqa", "--predictions", preds, "--dataset", path, "--task", "high", "--json")
    assert code == 0, err
    code, b, err = run_cli(
        "eval-iqa", "--method", "learned", "--checkpoint", high_ckpt, "--dataset", path, "--json"
    )
    assert code == 0, err
    a, b = json.loads(a), json.loads(b)
    assert b["task"] == "high" and b["method"] == "learned:high.pt"
    for k in ("plcc", "srcc", "krcc", "rmse"):
        assert a["criteria"][k] == pytest.approx(b["criteria"][k], abs=1e-6)
    assert read_iqa_checkpoint(high_ckpt)[0]["finished"] is True
    # a row's prediction does not depend on which rows are asked for with it (kernels are chosen by the
    # batch size, so a smaller last batch would round differently)
    model, info, _ = load_iqa(high_ckpt)
    cfg, rows = IQAConfig(**info["config"]), np.arange(0, 130)
    with torch.no_grad():
        whole = predict_rows(model, cfg, path, rows, batch=64)
        for part in (rows[3:4], rows[70:], rows[::7]):
            assert np.array_equal(predict_rows(model, cfg, path, part, batch=64), whole[part])


def test_gradient_maps_show_every_view_and_type(high_ckpt, tiny_build, tmp_path, run_cli):
    import cv2

    from myrmb_data.iqa.saliency import saliency

    code, out, err = run_cli("gradient-maps", high_ckpt, "--dataset", tiny_build[0], "--out", tmp_path / "g")
    assert code == 0, err
    files = sorted(p.name for p in (tmp_path / "g").glob("*.png"))
    assert len(files) == 7 and "overview.png" in files  # the reference, five types, the overview
    assert {f.split("-")[2] for f in files if f != "overview.png"} == {
        "none",
        "agn",
        "gb",
        "mb",
        "jpeg",
        "md",
    }
    tile = cv2.imread(str(tmp_path / "g" / next(f for f in files if "-agn-" in f)))
    assert tile.shape == (128, 3 * 128, 3)
    model, info, _ = load_iqa(high_ckpt)
    cfg = IQAConfig(**info["config"])
    sample = {k: v[0].numpy() for k, v in _batch("high", 1).items() if k in cfg.input_keys}
    score, maps = saliency(model, cfg, sample)
    with torch.no_grad():
        direct = model({k: torch.from_numpy(v)[None] for k, v in sample.items()})[0]
    assert score == pytest.approx(float(direct), abs=1e-5)
    for m in maps.values():
        assert m.shape == (128, 128) and m.min() >= 0 and m.max() == pytest.approx(1.0) and m.mean() > 0


@pytest.mark.slow
def test_clipiqa_plus_fine_tunes_only_its_prompts(weight_home, tiny_build, tmp_path):
    import open_clip

    from myrmb_data.iqa.deep import CLIPIQA_N_CTX, CLIPIQAPlus
    from myrmb_data.iqa.learned import predict_rows

    torch.manual_seed(0)
    clip = open_clip.create_model("RN50")
    weight_home("clip_rn50", clip.state_dict())
    ctx0 = 0.02 * torch.randn(2, CLIPIQA_N_CTX, 512)
    weight_home("clipiqa_plus_prompts", ctx0)
    out = tmp_path / "clip.pt"
    tr = IQATraining(1, 8, 1e-2, 0, 8, 4)  # one step on 8 samples (RN50 takes 0.25 s a view on a CPU thread)
    info = train_iqa(tiny_build[0], IQAConfig("low", model="clipiqa+"), tr, out)
    state = torch.load(out, weights_only=True)["state_dict"]
    assert list(state) == ["ctx"] and not torch.equal(state["ctx"], ctx0)  # only the prompts are stored
    model, _, _ = load_iqa(out, task="low", model="clipiqa+")
    assert torch.equal(model.clip_iqa.clip.visual.conv1.weight, clip.visual.conv1.weight)  # CLIP frozen
    # a sample's score is the mean over its views of CLIP-IQA+ with the learned prompts
    ref = CLIPIQAPlus(prompts=state["ctx"]).eval()
    from myrmb_data.store.dataset import MyRMBDataset

    ds = MyRMBDataset(tiny_build[0], "low", split=None, keys=("images/wrist45", "images/wrist225"))
    item = ds[3]
    with torch.no_grad():
        want = np.mean([float(ref(item[k].permute(2, 0, 1)[None].float() / 255)) for k in item])
    got = predict_rows(model, IQAConfig("low", model="clipiqa+"), tiny_build[0], np.array([3]))
    assert got[0] == pytest.approx(want, abs=1e-5)
    assert info["config"]["model"] == "clipiqa+"


@pytest.mark.slow
def test_baselines_submit_enters_a_learned_model(high_ckpt, tiny_build, tmp_path):
    """`baselines/submit.py --learned` (how the leaderboard's learned entries are made) enters the
    checkpoint's test predictions through `submit`, and the board rescores them identically."""
    import subprocess
    import sys
    from pathlib import Path

    from myrmb_data import leaderboard as lb

    path, _ = tiny_build
    board = tmp_path / "board"
    script = Path(__file__).parents[1] / "baselines" / "submit.py"
    res = subprocess.run(
        [sys.executable, script, path, "--methods", "--learned", high_ckpt, "--board", board],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    (rec,) = lb.load_submissions(board)
    assert rec["meta"]["method"].startswith("MyRMB multi-view IQA (multi-modal), ")
    assert rec["meta"]["task"] == "high" and rec["result"]["n"] == 2 * 25
    assert rec["meta"]["architecture"].endswith(" MLP (+ z and skill history)")
    assert lb.check(board, path) == []


def test_baselines_submit_names_what_a_low_level_multimodal_model_reads(baselines_script):
    """The low-level task has no skill history: its multi-modal entry says it reads z only."""
    submit = baselines_script("submit")
    assert (submit.non_image("high"), submit.non_image("low")) == ("z and skill history", "z")
