"""The confidence framework: REINFORCE loss, c in (0, 1), weighting, and the decision experiment."""

import json

import numpy as np
import pandas as pd
import pytest
import torch

import myrmb_data
from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.versions import library_versions
from myrmb_data.learning.confidence import (
    ConfidenceGenerator,
    DecisionConfig,
    IQAFeatures,
    confidence_reward,
    fixed_test_subset,
    normalise_rewards,
    reinforce_loss,
    train_decision,
    weighted_loss,
)
from myrmb_data.learning.experiment import quality_groups, run_experiment
from myrmb_data.store import dataset_digest
from myrmb_data.store.dataset import MyRMBDataset
from myrmb_data.tasks.presets import get_decision_preset


def test_reinforce_loss_matches_a_hand_computed_example():
    log_prob = torch.tensor([-1.0, -2.0, -0.5], requires_grad=True)
    reward = torch.tensor([1.0, 2.0, 3.0])
    # mean 2, population std sqrt(2/3): r_norm = [-1.2247, 0, 1.2247]
    rn = 1 / np.sqrt(2 / 3)
    want = -((-1.0) * (-rn) + 0.0 + (-0.5) * rn) / 3
    loss = reinforce_loss(log_prob, reward)
    assert float(loss.detach()) == pytest.approx(want, abs=1e-6)
    loss.backward()
    np.testing.assert_allclose(log_prob.grad.numpy(), [rn / 3, 0.0, -rn / 3], atol=1e-6)
    # the reward r = -c log p = c * NLL
    assert confidence_reward(torch.tensor([0.5]), torch.tensor([2.0])).item() == 1.0


def test_equal_rewards_normalise_to_zero_without_dividing_by_zero():
    r = torch.full((8,), 3.7)
    assert torch.equal(normalise_rewards(r), torch.zeros(8))
    lp = torch.randn(8, requires_grad=True)
    loss = reinforce_loss(lp, r)
    loss.backward()
    assert float(loss) == 0.0 and torch.equal(lp.grad, torch.zeros(8))
    assert torch.isfinite(normalise_rewards(torch.tensor([1.0]))).all()


def test_confidence_stays_inside_zero_one():
    gen = ConfidenceGenerator()
    q = torch.linspace(-3, 4, 200)
    for bias, log_std in [(0.0, 0.0), (60.0, 2.0), (-60.0, 2.0), (5.0, -5.0)]:
        with torch.no_grad():
            gen.mu.bias.fill_(bias)
            gen.log_std.fill_(log_std)
        c, u = gen.sample(q, torch.Generator().manual_seed(0))
        assert ((c > 0) & (c < 1)).all(), (bias, c.min(), c.max())
        assert torch.isfinite(gen.log_prob(q, u)).all()


def test_weighted_loss_with_unit_confidence_is_the_baseline_loss():
    nll = torch.tensor([0.3, 1.2, 2.5, 0.01], requires_grad=True)
    assert torch.equal(weighted_loss(nll, torch.ones(4)), nll.mean())
    assert float(weighted_loss(nll, torch.tensor([0.0, 0.0, 1.0, 1.0]))) == pytest.approx((2.5 + 0.01) / 4)


def test_quality_groups_are_five_equal_groups_bad_to_excellent():
    q = np.random.default_rng(0).random(103)
    g = quality_groups(q)
    assert sorted(np.bincount(g)) == [20, 21, 21, 21, 20] or set(np.bincount(g)) <= {20, 21}
    assert q[g == 0].max() <= q[g == 1].min() and q[g == 3].max() <= q[g == 4].min()


@pytest.mark.slow
def test_quality_variant_with_unit_quality_trains_exactly_like_the_baseline(tiny_build, iqa_ckpts):
    path = tiny_build[0]
    tr = get_decision_preset("tiny", "low")
    base = train_decision(path, DecisionConfig("low", "baseline"), tr, seed=1)
    feats = IQAFeatures(iqa_ckpts["low"], path, "low")
    feats.get = lambda rows: (torch.ones(len(rows)), None)  # an IQA model that calls every sample perfect
    same = train_decision(path, DecisionConfig("low", "quality"), tr, seed=1, iqa=feats)
    assert same["history"] == base["history"] and same["test"] == base["test"]
    conf = train_decision(
        path, DecisionConfig("low", "confidence"), tr, seed=1, iqa=IQAFeatures(iqa_ckpts["low"], path, "low")
    )
    assert 0 < conf["history"][0]["mean_confidence"] < 1
    with pytest.raises(MyRMBError, match="needs an IQA checkpoint"):
        train_decision(path, DecisionConfig("low", "confidence"), tr, seed=1)


@pytest.mark.slow
def test_train_policy_and_the_decision_experiment(tiny_build, iqa_ckpts, tmp_path, run_cli):
    path = tiny_build[0]
    ck = tmp_path / "dec.pt"
    code, out, err = run_cli(
        "train-policy",
        "--task",
        "high",
        "--variant",
        "confidence",
        "--quality-embedding",
        "--iqa",
        iqa_ckpts["high"],
        "--dataset",
        path,
        "--preset",
        "tiny",
        "--out",
        ck,
    )
    assert code == 0, err
    payload = torch.load(ck, weights_only=True)
    info = json.loads(payload["info_json"])
    assert info["config"] == {"task": "high", "variant": "confidence", "quality_embedding": True}
    assert info["trained_on"]["device"] == "cpu" and info["trained_on"]["processes"] == 1
    assert "mu.weight" in payload["generator"] and "mlp.0.weight" in payload["model"]
    code, _, err = run_cli(
        "train-policy",
        "--task",
        "high",
        "--variant",
        "quality",
        "--dataset",
        path,
        "--preset",
        "tiny",
        "--out",
        tmp_path / "x.pt",
    )
    assert code == 2 and "needs an IQA checkpoint" in err
    # the experiment is stopped after four of its eight runs, then continued with --resume
    d = tmp_path / "exp"

    class Stop(Exception):
        pass

    ticks = []

    def stop_after_four(n):
        ticks.append(n)
        if len(ticks) == 4:
            raise Stop

    kw = dict(preset="tiny", seeds=2, log=lambda *a: None)
    with pytest.raises(Stop):
        run_experiment(path, {"low": iqa_ckpts["low"]}, d, progress=stop_after_four, **kw)
    assert len(pd.read_csv(d / "runs.csv")) == 4 and not (d / "decision_table.md").exists()
    for seeds in (2, 3):  # the count is the interrupted experiment's, whatever this call asks for
        with pytest.raises(
            MyRMBError, match="holds an interrupted experiment \\(4 of 8 runs finished\\); pass resume=True"
        ):
            run_experiment(path, {"low": iqa_ckpts["low"]}, d, **{**kw, "seeds": seeds})
    damaged = tmp_path / "damaged"
    damaged.mkdir()
    (damaged / ".decision.progress.json").write_text('{"setup": "x", "runs": []}')
    with pytest.raises(MyRMBError, match="not a readable progress file .*; pass force=True to start over"):
        run_experiment(path, {"low": iqa_ckpts["low"]}, damaged, resume=True, **kw)
    with pytest.raises(MyRMBError, match="was run with another seeds; resume it with its own"):
        run_experiment(path, {"low": iqa_ckpts["low"]}, d, resume=True, **{**kw, "seeds": 3})
    code, out, err = run_cli(
        "experiment",
        "decision",
        "--dataset",
        path,
        "--iqa",
        iqa_ckpts["low"],
        "--preset",
        "tiny",
        "--seeds",
        "2",
        "--out",
        d,
        "--resume",
    )
    assert code == 0, err
    assert (
        "resuming: 4 of 8 runs finished before the stop" in out
        and not (d / ".decision.progress.json").exists()
    )
    meta = json.loads((d / "experiment.json").read_text())
    assert meta["runs_resumed"] == 4 and meta["dataset_digest"] == dataset_digest(path)
    threads = torch.get_num_threads()
    kernels = torch.backends.cpu.get_cpu_capability()
    assert meta["trained_on"] == [
        {"device": "cpu", "precision": "fp32", "processes": 1, "threads": threads, "kernels": kernels}
    ]
    assert meta["training"]["low"] == get_decision_preset("tiny", "low").to_dict()
    assert meta["toolkit_version"] == myrmb_data.__version__ and meta["libraries"] == library_versions()
    assert meta["libraries"]["torch"] == torch.__version__.split("+")[0]
    runs = pd.read_csv(d / "runs.csv")
    # a run's result does not depend on the runs before it in the process (the resumed process starts
    # cold): the fourth run, trained after three others, equals the same run trained alone
    cfg, tr = DecisionConfig("low", "quality", False), get_decision_preset("tiny", "low")
    alone = train_decision(
        path, cfg, tr, seed=1, iqa=IQAFeatures(iqa_ckpts["low"], path, "low"), log=lambda *a: None
    )
    row = runs[(runs.variant == "quality") & (runs.seed == 1)]
    assert row["mae"].item() == pytest.approx(alone["test"]["mae"], rel=0, abs=1e-12)
    assert len(runs) == 4 * 2 and set(runs.variant) == {"baseline", "quality", "confidence"}
    table = pd.read_csv(d / "decision_table.csv")
    assert list(table.columns) == ["variant", "low mae"] and len(table) == 4
    base = runs[(runs.variant == "baseline")]["mae"]
    assert table.loc[1, "low mae"] == f"{base.mean():.4f} ± {base.std(ddof=1):.4f}"
    # the floor: the train split's median action, scored on the runs' test subset
    train = np.stack([s["action"].numpy() for s in MyRMBDataset(path, "low", "train", keys=("action",))])
    test = MyRMBDataset(path, "low", "test", keys=("action",))
    truth = np.stack(
        [
            test[int(i)]["action"].numpy()
            for i in fixed_test_subset(len(test), get_decision_preset("tiny", "low"), "low")
        ]
    )
    assert table.loc[0, "variant"].startswith("constant predictor")
    assert float(table.loc[0, "low mae"]) == pytest.approx(
        np.abs(truth - np.median(train, 0)).mean(), abs=5e-5
    )
    groups = pd.read_csv(d / "quality_groups.csv")
    assert set(groups.group) == {"bad", "poor", "fair", "good", "excellent"}
    assert len(groups) == 4 * 5
    assert (d / "quality_groups.png").stat().st_size > 10_000 and (d / "quality_embedding.md").is_file()
