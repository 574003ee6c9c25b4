"""The house extends without edits to it: a task is a ``TaskSpec`` and a sampler, an IQA method with its
own weight file is one ``Method`` (a distortion is one registration: ``test_build``). Each test registers
its extension from here and runs it through the toolkit, touching no other module (issue 42)."""

import numpy as np
import pytest
import torch
from scipy import ndimage, stats

from myrmb_data.sources.synthetic import world
from myrmb_data.tasks import TASKS, Dense, Feature, TaskSpec, register_task, unregister_task
from myrmb_data.tasks.heads import Categorical
from myrmb_data.tasks.presets import PRESETS, PolicyTraining, TaskNumbers

TOY = TaskSpec(
    "toy",
    ("wrist45",),
    (
        Feature("z", np.dtype(np.float32), (), "end-effector (fingertip) height, metres", Dense(64)),
        # an input of the toy task's own, which its policy reads (a task owns its inputs)
        Feature("gap", np.dtype(np.float32), (2,), "a toy input: z doubled and the step mod 7", Dense(8)),
        Feature("side", np.dtype(np.int8), (), "which way the expert moves the gripper: 0 left, 1 right"),
    ),
    "toy: which way the gripper goes, from one wrist camera",
    label="side",
    head=Categorical(("left", "right"), "side"),
    fusion="mean",
)
TOY_NUMBERS = {
    "tiny": TaskNumbers(
        references=8, judge=PolicyTraining(n_train=32, n_val=16, steps=3, batch=8, lr=1e-3, width=8)
    )
}


def _toy_sample(w, seed: int, stream: str, i: int, draw: bool) -> dict[str, np.ndarray]:
    """A low-level Route step of the synthetic world, seen by one camera; the label is the side of vy."""
    low = world._low_sample(w, seed, f"toy-{stream}", i, draw)
    out = {
        "z": low["z"],
        "gap": np.array([2 * low["z"], low["step"] % 7], np.float32),
        "side": np.int8(low["action"][1] > 0),
        "episode": low["episode"],
        "step": low["step"],
    }
    if draw:
        out["images/wrist45"] = low["images/wrist45"]
    return out


@pytest.fixture
def toy_task():
    register_task(TOY, numbers=TOY_NUMBERS)
    world.register_sampler("toy", _toy_sample)
    yield TOY
    unregister_task("toy")
    world.unregister_sampler("toy")


@pytest.mark.slow  # a tiny build of three tasks: about 35 s
def test_a_registered_task_is_built_validated_labelled_and_evaluated(toy_task, tmp_path, monkeypatch, capfd):
    import myrmb_data as mr
    from myrmb_data.stats.competence import judge_report

    monkeypatch.setenv("MYRMB_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "toy.h5"
    capfd.readouterr()
    summary = mr.create_dataset(path, preset="tiny", log=lambda *a: None, progress=False)
    assert capfd.readouterr() == ("", "")  # issue 53: a quiet library when asked (it trains: > 2 s stages)
    assert summary["counts"]["toy"] == 8 * 26 and summary["counts"]["high"] == 10 * 26
    mr.validate(path)
    with mr.DatasetFile(path) as f:
        assert f.tasks == ("high", "low", "toy")
        idx = f.index("toy")
        side, ed = f.column("toy", "side"), f.column("toy", "ed")
        pred, correct = f.column("toy", "policy_side"), f.column("toy", "policy_correct")
        assert "images/wrist225" not in f.fields("toy")  # one view
        gap, steps = f.column("toy", "gap"), f.column("toy", "step")
    assert set(np.unique(side)) <= {0, 1} and np.array_equal(correct, pred == side)
    refs = idx["level"].to_numpy() == 0
    assert (ed[refs] == 0).all() and (ed[~refs] > 0).all()  # labelled by the toy judge's embeddings
    report = judge_report(path)["toy"]["competence"]
    assert report["noun"] == "side" and set(report["recall"]) == {"left", "right"}
    assert gap.shape == (8 * 26, 2) and np.array_equal(gap[:, 1], steps % 7)  # stored as sampled
    res = mr.evaluate(path, "toy", method="psnr", split=None, n_boot=0)
    assert res["task"] == "toy" and res["n"] == int((~refs).sum())
    assert -1 <= res["criteria"]["srcc"] <= 1
    out = mr.export(path, "hf", tmp_path / "hf")
    assert (tmp_path / "hf" / "toy").is_dir(), out


def test_a_tasks_own_input_is_read_by_its_policy(toy_task):
    """The toy task's ``gap`` reaches the policy's MLP through its declared encoding: it is one of the
    policy's inputs, has its own layer, and moving it moves the decision embedding."""
    from myrmb_data.judges.policy import Policy, PolicyConfig

    torch.manual_seed(0)
    policy = Policy(PolicyConfig.for_task("toy", width=8)).eval()
    assert policy.input_keys == ("images/wrist45", "z", "gap")
    assert policy.input_gap.weight.shape == (8, 2) and policy.norm.normalized_shape == (8 * 8 + 64 + 8,)
    batch = {
        "images/wrist45": torch.randint(0, 256, (2, 128, 128, 3), dtype=torch.uint8),
        "z": torch.tensor([0.1, 0.1]),
        "gap": torch.tensor([[0.2, 1.0], [0.2, 1.0]]),
    }
    moved = {**batch, "gap": torch.tensor([[0.2, 1.0], [0.2, 5.0]])}
    with torch.no_grad():
        a, b = policy.embed(batch), policy.embed(moved)
    assert torch.equal(a[0], b[0]) and not torch.equal(a[1], b[1])


def test_an_input_without_an_encoding_is_refused():
    from dataclasses import replace

    from myrmb_data.core.errors import MyRMBError

    unread = replace(TOY.features[1], encoding=None)
    spec = replace(TOY, name="toy4", features=(TOY.features[0], unread, TOY.features[2]))
    with pytest.raises(MyRMBError, match="task 'toy4': its inputs gap have no encoding"):
        register_task(spec)
    assert "toy4" not in TASKS


def test_a_task_without_a_sampler_or_with_a_bad_spec_is_refused(toy_task):
    from dataclasses import replace

    from myrmb_data.core.errors import MyRMBError
    from myrmb_data.sources.synthetic.world import SyntheticSource

    with pytest.raises(MyRMBError, match="already registered"):
        register_task(TOY)
    with pytest.raises(MyRMBError, match="label 'nope' is not one of its features"):
        register_task(replace(TOY, name="toy2", label="nope"))
    with pytest.raises(MyRMBError, match="task 'toy3': unknown presets huge; valid: paper, cpu, tiny"):
        register_task(replace(TOY, name="toy3"), numbers={"huge": TOY_NUMBERS["tiny"]})
    assert "toy3" not in TASKS and PRESETS["tiny"].tasks["toy"] == TOY_NUMBERS["tiny"]
    with pytest.raises(MyRMBError, match="unknown build preset 'paper' for task toy; valid presets: tiny"):
        PRESETS["paper"].count("toy")
    world.unregister_sampler("toy")
    with pytest.raises(MyRMBError, match="no sampler for task 'toy'"):
        SyntheticSource().references("toy", [0], seed=0)


# --- an IQA method with a weight file of its own ------------------------------------------------------


class EdgeScorer:
    """Full-reference: minus the mean absolute difference of the two images' grey levels filtered by the
    3x3 kernel its weight file holds (higher is better)."""

    def __init__(self, path) -> None:
        self.kernel = torch.load(path, map_location="cpu", weights_only=True)["kernel"].double()

    def _filtered(self, images: np.ndarray) -> torch.Tensor:
        grey = torch.from_numpy(images.astype(np.float64).mean(-1)).unsqueeze(1)  # (N, 1, H, W)
        return torch.nn.functional.conv2d(grey, self.kernel[None, None], padding=1)

    def score_group(self, ref: np.ndarray, dist: np.ndarray) -> np.ndarray:
        diff = self._filtered(dist) - self._filtered(ref[None])
        return -diff.abs().mean(dim=(1, 2, 3)).numpy()


@pytest.fixture
def edge_method(tmp_path):
    from myrmb_data.core.fileio import file_sha256
    from myrmb_data.iqa.base import Citation, Method, WeightFile
    from myrmb_data.iqa.registry import METHODS, register_method
    from myrmb_data.iqa.weights import WEIGHTS, locate

    folder = tmp_path / "weights"
    folder.mkdir()
    kernel = torch.tensor([[0.0, 1.0, 0.0], [1.0, -4.0, 1.0], [0.0, 1.0, 0.0]])  # a Laplacian
    torch.save({"kernel": kernel}, folder / "edges.pt")
    digest = file_sha256(folder / "edges.pt")
    url = "https://example.org/edges.pt"
    weight = WeightFile("toy_edges", "edges.pt", "torch_hub", url, digest, "a 3x3 edge kernel (toy)")
    method = Method(
        "toy-edges",
        "fr",
        higher_is_better=True,
        make=lambda o: EdgeScorer(locate("toy_edges", o.weights_dir)),
        weights=lambda o: ("toy_edges",),
        weight_files=(weight,),
        description="edge-map difference (toy)",
        cite=Citation("Toy edges", ("A. Tester",), architecture="hand-crafted"),
    )
    register_method(method)
    yield folder, kernel.numpy()
    del METHODS["toy-edges"], WEIGHTS["toy_edges"]


def test_a_registered_method_with_its_weight_file_is_evaluated(edge_method, tiny_build, tmp_path):
    import myrmb_data as mr
    from myrmb_data.iqa.base import MethodOptions

    folder, kernel = edge_method
    path = tiny_build[0]
    (tmp_path / "empty").mkdir()
    with pytest.raises(mr.MyRMBError, match="missing weight file edges.pt .*`myrmb weights import FILE`"):
        mr.evaluate(path, "low", method="toy-edges", opts=MethodOptions(weights_dir=tmp_path / "empty"))
    row = next(m for m in mr.methods(folder) if m["name"] == "toy-edges")
    assert row["ready"] and [w["state"] for w in row["weights"]] == ["ok"]

    res = mr.evaluate(
        path, "low", method="toy-edges", split=None, n_boot=0, opts=MethodOptions(weights_dir=folder)
    )
    # the same scores computed here with scipy, pooled over the views by their mean
    with mr.DatasetFile(path) as f:
        idx, q = f.index("low"), f.column("low", "q")
        base = np.array([f.reference_rows("low")[int(r)] for r in idx["ref_id"]])
        views = [f.column("low", f"images/{v}").astype(np.float64).mean(-1) for v in ("wrist45", "wrist225")]
    dist = np.flatnonzero(idx["level"].to_numpy() > 0)

    def edges(grey):
        return ndimage.correlate(grey, kernel.astype(np.float64), mode="constant")

    scores = np.mean([[-np.abs(edges(g[i]) - edges(g[base[i]])).mean() for i in dist] for g in views], axis=0)
    assert res["n"] == len(dist)
    assert res["criteria"]["srcc"] == pytest.approx(stats.spearmanr(scores, q[dist])[0], abs=1e-12)
