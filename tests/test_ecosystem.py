"""Where users already work: each output loaded with the library that reads it (Hugging Face datasets and
huggingface_hub, pyiqa's dataset classes, LeRobot's layout, torchvision, albumentations, a DataLoader)."""

import importlib.metadata
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import torch

import myrmb_data as mr
from myrmb_data import distortions as D
from myrmb_data.core.errors import MyRMBError
from myrmb_data.distortions.transforms import MyRMBDistortion, corrupt, get_corruption_names
from myrmb_data.store import DatasetFile
from myrmb_data.store.dataset import key_name
from myrmb_data.tasks import SKILLS, task_spec


def _rows(path: Path, task: str) -> pd.DataFrame:
    with DatasetFile(path) as f:
        idx = f.index(task)
        idx["q"] = f.column(task, "q")
        return idx


def _image(path: Path, task: str, view: str, sample_id: str) -> np.ndarray:
    with DatasetFile(path) as f:
        row = int(np.flatnonzero(f.index(task)["sample_id"].to_numpy() == sample_id)[0])
        return f.image(task, f"images/{view}", row)


def _png(path: Path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


# ---- Hugging Face -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def hf_export(tiny_build, tmp_path_factory):
    out = tmp_path_factory.mktemp("hf") / "tiny_hf"
    mr.export(tiny_build[0], "hf", out)
    return out


def _load(out: Path, task: str, tmp_path: Path, **kw):
    import datasets

    return datasets.load_dataset(str(out), task, cache_dir=str(tmp_path / "cache"), **kw)


@pytest.mark.slow
def test_hf_export_is_typed_with_class_labels_and_the_hubs_split_names(tiny_build, hf_export, tmp_path):
    import datasets

    path, _ = tiny_build
    val = _load(hf_export, "high", tmp_path, split="validation")  # the file's "val"
    assert val.num_rows == int((_rows(path, "high")["split"] == "val").sum())
    feats = val.features
    assert feats["skill"].names == list(SKILLS) and feats["policy_skill"].names == list(SKILLS)
    assert feats["level"].names == ["reference", "1", "2", "3", "4", "5"]
    with DatasetFile(path) as f:
        assert feats["distortion"].names == ["none", *f.types]
    assert isinstance(feats["history"].feature, datasets.ClassLabel)
    row = val[7]
    assert feats["distortion"].int2str(row["distortion"]) == row["sample_id"].split("-")[2]
    assert feats["split"].int2str(row["split"]) == "validation"
    batch = val.with_format("torch")[:4]
    assert batch["skill"].dtype == torch.int64  # ready for F.cross_entropy


@pytest.mark.slow
def test_hf_rows_carry_their_reference_for_full_reference_methods(tiny_build, hf_export, tmp_path):
    path, _ = tiny_build
    test = _load(hf_export, "low", tmp_path, split="test")
    refs = {}
    for row in test:
        if row["level"] == 0:
            refs[row["ref_id"]] = row
    row = test[9]
    assert row["level"] > 0
    for v in task_spec("low").views:
        ref = np.asarray(row[f"reference.images.{v}"])
        assert np.array_equal(ref, np.asarray(refs[row["ref_id"]][f"images.{v}"]))
        assert np.array_equal(np.asarray(row[f"images.{v}"]), _image(path, "low", v, row["sample_id"]))


@pytest.mark.slow
def test_hf_card_is_hub_metadata_that_huggingface_hub_parses(tiny_build, hf_export, tmp_path):
    from datasets.info import DatasetInfosDict
    from huggingface_hub import DatasetCard

    card = DatasetCard.load(hf_export / "README.md")  # the Hub's own parser, no network
    data = card.data.to_dict()
    assert data["license"] == "mit" and data["size_categories"] == ["n<1K"]
    assert {"robotics", "image-classification"} <= set(data["task_categories"])
    assert [c["config_name"] for c in data["configs"]] == ["high", "low"]
    assert "@article{wang_myrmb" in card.text and "## Fields" in card.text
    infos = DatasetInfosDict.from_dataset_card_data(card.data)
    loaded = _load(hf_export, "high", tmp_path)
    assert infos["high"].features == loaded["train"].features
    assert infos["high"].splits["validation"].num_examples == loaded["validation"].num_rows


# ---- image folders: pyiqa and KADID-10k -------------------------------------------------------------


@pytest.fixture(scope="module")
def folder_export(tiny_build, tmp_path_factory):
    out = tmp_path_factory.mktemp("folder") / "tiny_iqa"
    mr.export(tiny_build[0], "iqa-folder", out)
    return out


def test_iqa_folder_loads_in_pyiqas_no_reference_and_full_reference_datasets(tiny_build, folder_export):
    from pyiqa.data.general_fr_dataset import GeneralFRDataset
    from pyiqa.data.general_nr_dataset import GeneralNRDataset

    path, _ = tiny_build
    rows = _rows(path, "high")
    q = dict(zip(rows["sample_id"], rows["q"]))
    root = folder_export / "high"  # one folder per task (issue 53): one task's q in each
    common = {"dataroot_target": str(root), "phase": "test", "split_index": "split"}
    nr = GeneralNRDataset({**common, "meta_info_file": str(root / "meta_info_nr.csv")})
    assert len(nr) == int((rows["split"] == "test").sum()) * len(task_spec("high").views)  # references too
    table = pd.read_csv(root / "meta_info_nr.csv")
    item, first = nr[0], table[table["split"] == "test"].iloc[0]
    assert Path(item["img_path"]).name == Path(first["dist_name"]).name
    assert float(item["mos_label"]) == pytest.approx(q[first["sample_id"]], rel=1e-6)
    got = (item["img"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    assert np.array_equal(got, _image(path, "high", first["view"], first["sample_id"]))
    fr = GeneralFRDataset({**common, "meta_info_file": str(root / "meta_info.csv")})
    pair = fr[0]
    ref = Path(pair["img_path"]).name.split("_")[0] + ".png"  # KADID's rule: the name's first part
    assert Path(pair["ref_img_path"]).name == ref


def test_iqa_folder_has_kadid10ks_dmos_csv(tiny_build, folder_export):
    path, _ = tiny_build
    for task in ("high", "low"):
        dmos = pd.read_csv(folder_export / task / "dmos.csv")
        assert list(dmos.columns)[:4] == ["dist_img", "ref_img", "dmos", "var"]
        assert {"split", "view", "sample_id"} <= set(dmos.columns)
        rows = _rows(path, task)
        q = dict(zip(rows["sample_id"], rows["q"]))
        split = dict(zip(rows["sample_id"], rows["split"]))
        assert len(dmos) == int((rows["level"] > 0).sum()) * len(task_spec(task).views)
        assert (dmos["var"] == 0).all()  # one judge: no spread between raters
        assert (dmos["ref_img"] == dmos["dist_img"].str.split("_").str[0] + ".png").all()
        assert (dmos["dist_img"].str.fullmatch(r"R\d{5}-[a-z0-9]+_\d\d_\d\d\.png")).all()
        assert (dmos["split"] == dmos["sample_id"].map(split)).all()
        for r in dmos.iloc[::61].itertuples():
            assert r.dmos == pytest.approx(q[r.sample_id], rel=1e-6)
            img = _png(folder_export / task / "images" / r.dist_img)
            assert np.array_equal(img, _image(path, task, r.view, r.sample_id))
            ref_sid = rows.loc[(rows["ref_id"] == rows.set_index("sample_id").loc[r.sample_id, "ref_id"])
                               & (rows["level"] == 0), "sample_id"].iloc[0]  # fmt: skip
            ref = _png(folder_export / task / "images" / r.ref_img)
            assert np.array_equal(ref, _image(path, task, r.view, ref_sid))


def test_a_pyiqa_loop_on_the_iqa_folder_gives_eval_iqas_srcc(tiny_build, folder_export):
    """Issue 53: PSNR computed by pyiqa on each task's exported pairs, pooled over each sample's views
    as the benchmark pools them, ranks the test split as `eval-iqa --method psnr` does."""
    import pyiqa
    from pyiqa.data.general_fr_dataset import GeneralFRDataset
    from scipy import stats

    path, _ = tiny_build
    psnr = pyiqa.create_metric("psnr", device="cpu")
    for task in ("high", "low"):
        root = folder_export / task
        opts = {"dataroot_target": str(root), "phase": "test", "split_index": "split"}
        fr = GeneralFRDataset({**opts, "meta_info_file": str(root / "meta_info.csv")})
        table = pd.read_csv(root / "meta_info.csv")
        table = table[table["split"] == "test"].reset_index(drop=True)
        scores = []
        for i in range(len(fr)):
            item = fr[i]
            assert Path(item["img_path"]).name == Path(table["dist_name"][i]).name
            scores.append(float(psnr(item["img"][None], item["ref_img"][None])))
        table["psnr"] = scores
        pooled = table.groupby("sample_id").agg(psnr=("psnr", "mean"), q=("score", "first"))
        srcc = stats.spearmanr(pooled["psnr"], pooled["q"])[0]
        want = mr.evaluate(path, task, method="psnr", n_boot=0)
        assert want["n"] == len(pooled)
        assert srcc == pytest.approx(want["criteria"]["srcc"], abs=1e-9)


# ---- LeRobot ----------------------------------------------------------------------------------------


LEROBOT = Path(__file__).resolve().parents[1] / ".lerobot"  # lerobot 0.4.4, installed by setup.sh
READER = Path(__file__).with_name("lerobot_reader.py")


def _nested(value) -> np.ndarray:
    """A list column of nested lists, as Parquet gives it back (arrays of arrays), as one array."""
    return np.array(json.loads(json.dumps(value, default=lambda a: a.tolist())), np.float64)


def _lerobot_reads(*roots: Path) -> dict[str, dict]:
    """What LeRobot's own code makes of exported task folders (``tests/lerobot_reader.py``), by folder."""
    assert (LEROBOT / "lerobot").is_dir(), f"{LEROBOT}: missing; ./setup.sh installs lerobot there"
    env = {**__import__("os").environ, "PYTHONPATH": str(LEROBOT)}
    done = subprocess.run(
        [sys.executable, str(READER), *map(str, roots)], env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout)


@pytest.mark.slow
def test_lerobot_export_is_whole_demonstrations_that_lerobot_loads(tiny_build, tmp_path, run_cli):
    """``LeRobotDataset`` (lerobot 0.4.4) loads each task: episodes are whole source episodes, one per
    distortion and level, ``delta_timestamps`` gives the real neighbouring frames, and stats.json is what
    LeRobot's own stats functions compute; the frame the build sampled is the stored sample, with its q."""
    import pyarrow.parquet as pq

    path, summary = tiny_build
    out = tmp_path / "tiny_lerobot"
    code, _, err = run_cli("export", path, "--format", "lerobot", "--out", out, "--episodes", "1")
    assert code == 0, err
    read = _lerobot_reads(out / "high", out / "low")
    build = DatasetFile(path)
    for task in ("high", "low"):
        root = out / task
        info = json.loads((root / "meta" / "info.json").read_text())
        seen = read[str(root)]
        rows = _rows(path, task)
        per_ref = int((rows["ref_id"] == rows["ref_id"].iloc[0]).sum())
        assert seen["episodes"] == 3 * per_ref  # the first reference of each split, clean and distorted
        assert min(seen["lengths"]) > 1 and seen["frames"] == info["total_frames"]
        assert seen["fps"] == {"high": 1, "low": 10}[task]
        assert seen["action_is_pad"] == [False] * 3 and seen["image_is_pad"] == [False] * 2
        assert np.array_equal(seen["action"], seen["neighbours"])  # frames t-1, t, t+1 of one episode
        width = len(info["features"]["observation.state"]["names"])
        assert seen["state_shape"] == ([] if width == 1 else [width]) and width == {"high": 7, "low": 1}[task]
        stats = json.loads((root / "meta" / "stats.json").read_text())
        assert set(stats) == set(seen["stats"])
        for key, s in stats.items():
            for name, value in s.items():
                assert np.allclose(value, seen["stats"][key][name], rtol=1e-6, atol=1e-7), (key, name)
        episodes = pd.read_parquet(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
        for e, by_key in seen["image_episodes"].items():  # LeRobot's image stats of a few episodes
            for key, s in by_key.items():
                for name, value in s.items():
                    assert np.allclose(
                        _nested(episodes.iloc[int(e)][f"stats/{key}/{name}"]), value, rtol=1e-6
                    )
        assert "q01" in stats["action"] and np.shape(
            stats["observation.images." + task_spec(task).views[0]]["q99"]
        ) == (3, 1, 1)
        data = pd.concat(pq.read_table(p).to_pandas() for p in sorted(root.glob("data/chunk-000/*.parquet")))
        names = info["features"]["distortion.type"]["names"]
        view = task_spec(task).views[0]
        for ep in episodes.to_dict("records"):
            frames = data[data["episode_index"] == ep["episode_index"]]
            n = ep["length"]
            assert len(frames) == n and frames["frame_index"].tolist() == list(range(n))
            assert np.allclose(frames["timestamp"], np.arange(n) / info["fps"])
            assert frames["observation.state"].map(np.ravel).map(tuple).nunique() > 1  # the robot moves
            labelled = frames[frames["quality.labelled"] == 1]
            assert (
                len(labelled) == 1 and frames.loc[frames["quality.labelled"] == 0, "quality.q"].isna().all()
            )
            match = rows[
                (rows["ref_id"] == ep["myrmb/ref_id"])
                & (rows["distortion"] == names[int(labelled["distortion.type"].iloc[0])])
                & (rows["level"] == int(labelled["distortion.level"].iloc[0]))
            ]
            assert len(match) == 1
            assert float(labelled["quality.q"].iloc[0]) == pytest.approx(float(match["q"].iloc[0]), rel=1e-6)
            img = cv2.imdecode(
                np.frombuffer(labelled[f"observation.images.{view}"].iloc[0]["bytes"], np.uint8), 1
            )
            assert np.array_equal(img[..., ::-1], build.image(task, f"images/{view}", int(match.index[0])))
    build.close()
    assert json.loads((out / "export.json").read_text())["source_content_digest"] == summary["content_digest"]


def test_lerobot_export_refuses_episodes_that_render_otherwise(tiny_build, tmp_path, run_cli, monkeypatch):
    """A source that no longer renders the build's sampled frame (another toolkit or world) is refused,
    one line naming the file, and nothing is written."""
    from myrmb_data.sources.synthetic.world import SyntheticSource

    real = SyntheticSource.episode

    def shifted(self, task, episode, seed, stream="reference"):
        ep = real(self, task, episode, seed, stream)
        for key in ep.arrays:
            if key.startswith("images/"):
                ep.arrays[key] = ep.arrays[key] ^ np.uint8(1)
        return ep

    monkeypatch.setattr(SyntheticSource, "episode", shifted)
    out = tmp_path / "refused"
    code, _, err = run_cli("export", tiny_build[0], "--format", "lerobot", "--out", out, "--episodes", "1")
    assert code == 2 and str(tiny_build[0]) in err and "renders differently" in err
    assert not out.exists() and not list(tmp_path.iterdir())
    code, _, err = run_cli("export", tiny_build[0], "--format", "hf", "--out", out, "--episodes", "1")
    assert code == 2 and "lerobot format only" in err and not out.exists()


# ---- transforms -------------------------------------------------------------------------------------


def _picture() -> np.ndarray:
    y, x = np.mgrid[0:48, 0:64]
    return np.stack([x * 4, y * 5, (x + y) * 2], -1).clip(0, 255).astype(np.uint8)


def test_the_transform_takes_pil_ndarray_grey_and_keeps_tv_tensors():
    from PIL import Image
    from torchvision import tv_tensors
    from torchvision.transforms import v2

    img = _picture()
    t = MyRMBDistortion("agn", 3, seed=5)
    want = MyRMBDistortion("agn", 3, seed=5)(img)  # call 0 of an identical transform
    assert want.shape == img.shape and want.dtype == np.uint8 and not np.array_equal(want, img)
    assert np.array_equal(np.asarray(t(Image.fromarray(img))), want)  # PIL in, PIL out, the same draw
    chw = img.transpose(2, 0, 1)
    assert MyRMBDistortion("gb", 2)(chw).shape == chw.shape  # CHW ndarray stays CHW
    assert MyRMBDistortion("gb", 2)(img.astype(np.float32) / 255).dtype == np.float32
    grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    for g in (grey, grey[..., None], Image.fromarray(grey)):
        out = MyRMBDistortion("gb", 4)(g)
        assert np.asarray(out).shape == np.asarray(g).shape
        assert np.abs(np.asarray(out, float) - np.asarray(g, float)).mean() > 0.5  # blurred
    tv = tv_tensors.Image(torch.from_numpy(chw.copy()))
    out = v2.Compose([MyRMBDistortion("jpeg", 5), v2.ToDtype(torch.float32, scale=True)])(tv)
    assert isinstance(out, tv_tensors.Image) and out.dtype == torch.float32
    assert isinstance(MyRMBDistortion("md", 2)(tv_tensors.Image(tv[:1])), tv_tensors.Image)  # one channel
    with pytest.raises(MyRMBError, match="1 or 3 channels"):
        MyRMBDistortion("gb", 2)(np.zeros((8, 8, 4), np.uint8))


def test_the_transform_has_p_and_a_level_range():
    img = _picture()
    t = MyRMBDistortion("agn", (1, 5), seed=0, p=0.5)
    changed = [not np.array_equal(t(img), img) for _ in range(200)]
    assert 70 < sum(changed) < 130
    levels = MyRMBDistortion("gb", (2, 4), seed=1)
    blurs = {float(np.abs(levels(img).astype(float) - img).mean()).__round__(3) for _ in range(40)}
    assert len(blurs) == 3  # three levels, each a fixed blur
    assert MyRMBDistortion("gb", 3, p=0.0)(img) is not img and np.array_equal(
        MyRMBDistortion("gb", 3, p=0.0)(img), img
    )
    for bad, msg in (((5, 2), "is empty"), ((0, 3), "outside 1..5")):
        with pytest.raises(MyRMBError, match=msg):
            MyRMBDistortion("gb", bad)
    with pytest.raises(MyRMBError, match="one level and p=1"):
        MyRMBDistortion("gb", (1, 3), seed=0, key=("high", 0, "side"))


def test_imagecorruptions_call_and_names(tiny_build):
    img = _picture()
    assert get_corruption_names() == ["agn", "gb", "mb", "jpeg", "md"] == mr.get_corruption_names("common")
    assert set(get_corruption_names("all")) >= set(get_corruption_names())
    out = corrupt(img, severity=3, corruption_name="gb")
    assert out.shape == img.shape and out.dtype == np.uint8
    assert np.array_equal(corrupt(img, severity=3, corruption_number=1), out)  # "gb" is name 1
    rng = D.image_rng(0, "agn", 2, ("k",))
    want = corrupt(img, severity=2, corruption_name="agn", rng=D.image_rng(0, "agn", 2, ("k",)))
    with pytest.warns(DeprecationWarning):
        assert np.array_equal(corrupt(img, "agn", 2, rng), want)  # the old call, one release more
    assert corrupt(img[..., 0], severity=1, corruption_name="jpeg").shape == img.shape[:2]
    with pytest.raises(MyRMBError, match="corruption_number"):
        corrupt(img, severity=1)


def test_imagecorruptions_examples_run_with_its_names():
    """Issue 53: imagecorruptions' README examples, run against ours; its names with a counterpart are
    ours under another name (the same draws), the rest are refused by name."""
    image = _picture()
    for name, ours in (
        ("gaussian_noise", "agn"),
        ("gaussian_blur", "gb"),
        ("motion_blur", "mb"),
        ("jpeg_compression", "jpeg"),
    ):
        corrupted = corrupt(image, corruption_name=name, severity=1, rng=np.random.default_rng(3))
        assert corrupted.dtype == np.uint8 and corrupted.shape == image.shape
        same = corrupt(image, corruption_name=ours, severity=1, rng=np.random.default_rng(3))
        assert np.array_equal(corrupted, same) and not np.array_equal(corrupted, image)
    assert get_corruption_names("blur") == ["motion_blur"] and get_corruption_names("weather") == []
    assert get_corruption_names("noise") == ["gaussian_noise"]
    assert get_corruption_names("validation") == ["gaussian_blur"]
    assert get_corruption_names("digital") == ["jpeg_compression"]
    for corruption in get_corruption_names("blur"):  # the README's loop
        for severity in range(5):
            assert corrupt(image, corruption_name=corruption, severity=severity + 1).shape == image.shape
    with pytest.raises(ValueError, match="imagecorruptions' 'snow' has no counterpart in MyRMB"):
        corrupt(image, corruption_name="snow", severity=1)
    with pytest.raises(ValueError, match="valid: common, all, noise, blur"):
        get_corruption_names("robustness")


def test_corrupt_returns_uint8_for_0_255_images_of_any_dtype():
    """Issue 53: as imagecorruptions, an image in 0..255 of any dtype comes back uint8; float in [0, 1]
    keeps its dtype; out of range is refused."""
    image = _picture()
    want = corrupt(image, severity=2, corruption_name="gb")
    for dtype in (np.float64, np.float32, np.int64, np.int32, np.uint16):
        out = corrupt(image.astype(dtype), severity=2, corruption_name="gb")
        assert out.dtype == np.uint8 and np.array_equal(out, want), dtype
    unit = corrupt(image.astype(np.float32) / 255, severity=2, corruption_name="gb")
    assert unit.dtype == np.float32 and np.array_equal((unit * 255).round().astype(np.uint8), want)
    for bad in (image.astype(np.int64) * 2, image.astype(np.float64) - 10):
        with pytest.raises(ValueError, match="corrupt: image: an image must lie in 0..255"):
            corrupt(bad, severity=2, corruption_name="gb")


def test_an_unseeded_transform_draws_from_torchs_generator():
    """Issue 53: like torchvision's random transforms, torch.manual_seed repeats an unseeded draw."""
    image, t = _picture(), MyRMBDistortion("agn", (1, 5))
    torch.manual_seed(7)
    first = [t(image) for _ in range(3)]
    torch.manual_seed(7)
    again = [t(image) for _ in range(3)]
    assert all(np.array_equal(a, b) for a, b in zip(first, again))
    assert not np.array_equal(first[0], first[1])


def test_albumentations_pipeline_with_p_and_severity_range():
    import albumentations as A

    from myrmb_data.distortions.albu import AlbuDistortion

    img = _picture()
    make = lambda: A.Compose([AlbuDistortion("agn", severity=(1, 5), p=1.0)], seed=3)  # noqa: E731
    a, b = make()(image=img)["image"], make()(image=img)["image"]
    assert (
        a.shape == img.shape and a.dtype == np.uint8 and np.array_equal(a, b) and not np.array_equal(a, img)
    )
    never = A.Compose([AlbuDistortion("agn", p=0.0)], seed=3)
    assert np.array_equal(never(image=img)["image"], img)
    some = A.Compose([AlbuDistortion("gb", severity=(1, 5), p=0.5)], seed=1)
    changed = [not np.array_equal(some(image=img)["image"], img) for _ in range(60)]
    assert 15 < sum(changed) < 45
    grey = A.Compose([AlbuDistortion("gb", severity=2, p=1.0)])(image=img[..., :1])["image"]
    assert grey.shape == (48, 64, 1)
    assert mr.AlbuDistortion is AlbuDistortion


class _Views(torch.utils.data.Dataset):
    def __init__(self, n: int) -> None:
        self.img = torch.from_numpy(_picture()).permute(2, 0, 1).contiguous()
        self.t = MyRMBDistortion("agn", 3, seed=11)
        self.n = n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> torch.Tensor:
        return self.t(self.img)


def test_seeded_noise_differs_between_dataloader_workers_and_epochs():
    ds = _Views(4)

    def epoch(loader) -> list[torch.Tensor]:
        return [b[0] for b in loader]

    torch.manual_seed(0)
    loader = torch.utils.data.DataLoader(ds, batch_size=1, num_workers=2)
    first, second = epoch(loader), epoch(loader)
    assert not torch.equal(first[0], first[1])  # worker 0's first item and worker 1's
    assert not torch.equal(first[0], second[0])  # another epoch, other draws
    torch.manual_seed(0)
    again = epoch(torch.utils.data.DataLoader(ds, batch_size=1, num_workers=2))
    assert all(torch.equal(a, b) for a, b in zip(first, again))  # reproducible under torch.manual_seed


# ---- the Dataset ------------------------------------------------------------------------------------


def test_dataset_targets_are_int64_keys_match_the_exports_and_pairs_are_optional(tiny_build):
    import torch.nn.functional as F

    path, _ = tiny_build
    ds = mr.MyRMBDataset(path, "high", "train", pair_reference=True)
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=6)))
    assert batch["skill"].dtype == torch.int64 and batch["level"].dtype == torch.int64
    assert float(F.cross_entropy(torch.zeros(6, len(SKILLS)), batch["skill"])) > 0
    from myrmb_data.exports.hf import hf_features

    with DatasetFile(path) as f:
        columns = set(hf_features("high", f.params, f.types))
    assert set(ds[0]) <= columns  # one naming: the Dataset's keys are the export's columns
    assert "reference.images.side" in ds[0] and key_name("images/side") == "images.side"
    ref = ds[0]["reference.images.side"]
    with DatasetFile(path) as f:
        row = f.reference_rows("high")[int(ds[0]["ref_id"])]
        assert np.array_equal(ref.numpy(), f.image("high", "images/side", row))
    with pytest.warns(DeprecationWarning, match="images.side"):
        assert torch.equal(batch["images/side"], batch["images.side"])  # the file's spelling, an alias
    assert set(mr.MyRMBDataset(path, "low", "test", keys=("images/wrist45", "q"))[0]) == {
        "images.wrist45",
        "q",
    }


# ---- the library ------------------------------------------------------------------------------------


def test_the_library_is_typed_documented_and_described():
    from importlib.resources import files

    assert files("myrmb_data").joinpath("py.typed").is_file()
    assert (
        mr.Method.__module__ == "myrmb_data.iqa.base" and mr.MethodOptions.__module__ == "myrmb_data.iqa.base"
    )
    meta = importlib.metadata.metadata("myrmb")
    assert "Typing :: Typed" in meta.get_all("Classifier")
    assert any("rail.eecs.berkeley.edu" in u for u in meta.get_all("Project-URL"))
    extra = [r for r in importlib.metadata.requires("myrmb") if 'extra == "pyiqa"' in r]
    assert extra and not any(n in r for r in extra for n in ("opencv-python ", "transformers", "pyiqa>"))


@pytest.mark.slow
def test_the_api_reference_builds_from_the_docstrings(tmp_path):
    res = subprocess.run(
        [sys.executable, str(Path(__file__).parents[1] / "docs" / "api.py"), str(tmp_path / "api")],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    page = (tmp_path / "api" / "myrmb_data" / "store" / "dataset.html").read_text()
    assert "MyRMBDataset" in page and "opens the file lazily" in page
    assert (tmp_path / "api" / "myrmb_data" / "exports" / "lerobot.html").is_file()
    transforms = tmp_path / "api" / "myrmb_data" / "distortions" / "transforms.html"
    assert "corruption_name" in transforms.read_text()


def test_pyiqa_install_hint_keeps_opencv_headless(tiny_build, run_cli, monkeypatch):
    from myrmb_data.core.errors import install_hint

    assert "--no-deps" in install_hint("pyiqa") and install_hint("hf") == "pip install 'myrmb[hf]'"
    monkeypatch.setitem(sys.modules, "pyiqa", None)
    code, _, err = run_cli("eval-iqa", "--method", "pyiqa:psnr", "--dataset", tiny_build[0])
    assert code == 2 and "pip install --no-deps 'pyiqa" in err
