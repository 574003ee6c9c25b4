import multiprocessing as mp
from pathlib import Path

import cv2
import numpy as np
import pytest
from skimage.metrics import peak_signal_noise_ratio

from myrmb_data import distortions as D
from myrmb_data.core.errors import MyRMBError
from myrmb_data.sources import get_source


@pytest.fixture(scope="module")
def views():
    """60 reference views of the synthetic world (20 samples x 3 cameras)."""
    b = get_source().references("high", range(20), seed=0).arrays
    return np.concatenate([b["images/side"], b["images/wrist45"], b["images/wrist225"]])


def _keys(n, view="side"):
    return [("high", i, view) for i in range(n)]


@pytest.mark.parametrize("name", D.PAPER_TYPES)
def test_mean_psnr_falls_strictly_with_level(views, name):
    psnr = []
    for level in range(1, 6):
        out = D.distort(views, name, level, seed=0, keys=_keys(len(views))).images
        psnr.append(np.mean([peak_signal_noise_ratio(r, d, data_range=255) for r, d in zip(views, out)]))
    assert all(a > b for a, b in zip(psnr, psnr[1:])), psnr


@pytest.mark.parametrize("name", D.PAPER_TYPES)
def test_batch_equals_one_at_a_time_and_seed_fixes_bytes(views, name):
    imgs = views[:13]
    keys = _keys(13)
    batch = D.distort(imgs, name, 4, seed=7, keys=keys)
    alone = [D.distort(imgs[i : i + 1], name, 4, seed=7, keys=[keys[i]]) for i in range(13)]
    np.testing.assert_array_equal(batch.images, np.concatenate([a.images for a in alone]))
    for p, v in batch.params.items():
        np.testing.assert_array_equal(v, np.concatenate([a.params[p] for a in alone]))
    again = D.distort(imgs, name, 4, seed=7, keys=keys)
    np.testing.assert_array_equal(batch.images, again.images)


def _distort_in_child(args):
    imgs, name, seed = args
    return D.distort(imgs, name, 5, seed, _keys(len(imgs))).images


def test_same_bytes_in_another_process(views):
    imgs = views[:6]
    ctx = mp.get_context("spawn")
    with ctx.Pool(1) as pool:
        child = pool.map(_distort_in_child, [(imgs, name, 3) for name in D.PAPER_TYPES])
    for name, img in zip(D.PAPER_TYPES, child):
        np.testing.assert_array_equal(img, D.distort(imgs, name, 5, 3, _keys(6)).images)


def test_random_draws_depend_on_seed_and_key(views):
    img = views[:1]
    a = D.distort(img, "agn", 3, seed=0, keys=[("high", 0, "side")]).images
    assert not np.array_equal(a, D.distort(img, "agn", 3, seed=1, keys=[("high", 0, "side")]).images)
    assert not np.array_equal(a, D.distort(img, "agn", 3, seed=0, keys=[("high", 0, "wrist45")]).images)
    m1 = D.distort(img, "mb", 3, seed=0, keys=[("high", 0, "side")]).params["motion_angle"]
    m2 = D.distort(img, "mb", 3, seed=0, keys=[("high", 1, "side")]).params["motion_angle"]
    assert m1 != m2


def test_noise_has_the_stated_sigma_in_every_channel():
    flat = np.full((4, 128, 128, 3), 128, np.uint8)  # far from the clipping bounds
    out = D.distort(flat, "agn", 2, seed=0, keys=_keys(4)).images.astype(float) - 128
    sigma = D.AGN_SIGMA[1] * 255
    for ch in range(3):
        assert out[..., ch].std() == pytest.approx(sigma, rel=0.03)
        assert abs(out[..., ch].mean()) < 0.3


def test_gaussian_blur_matches_opencv_reference(views):
    for sigma in D.GB_SIGMA:
        k = D.gaussian_kernel_size(sigma)
        ref = cv2.GaussianBlur(views[0], (k, k), sigma, borderType=cv2.BORDER_REFLECT_101)
        assert np.abs(D.gaussian_blur(views[0], sigma).astype(int) - ref).max() <= 1


def test_motion_kernel_is_a_normalised_line():
    for length in (1.5, 3.0, 9.0, 17.0):
        for angle in (0.0, 33.0, 90.0, 145.0):
            k = D.motion_kernel(length, angle)
            assert k.sum() == pytest.approx(1.0, abs=1e-6) and k.shape[0] % 2 == 1
    np.testing.assert_allclose(D.motion_kernel(5, 0.0)[2], np.full(5, 0.2), atol=1e-7)
    np.testing.assert_allclose(D.motion_kernel(5, 90.0)[:, 2], np.full(5, 0.2), atol=1e-7)


def test_motion_blur_blurs_along_its_direction_only():
    img = np.zeros((1, 64, 64, 3), np.uint8)
    img[0, 32, 32] = 255  # a point light
    out = D.motion_blur(img[0], 9.0, 0.0)[..., 0]
    ys, xs = np.nonzero(out)
    assert set(ys) == {32} and xs.min() == 28 and xs.max() == 36


def test_jpeg_batch_codes_each_image_alone(views):
    for n in (1, 7, 64, 65, 60):
        batch = D.jpeg_batch(views[:n], 18)
        np.testing.assert_array_equal(batch, np.stack([D.jpeg(v, 18) for v in views[:n]]))
    odd = np.ascontiguousarray(views[:3, :120, :100])  # not a multiple of the 16-pixel unit
    np.testing.assert_array_equal(D.jpeg_batch(odd, 30), np.stack([D.jpeg(v, 30) for v in odd]))


def test_jpeg_is_a_real_codec_round_trip(views):
    import simplejpeg

    out = D.jpeg(views[0], 10)
    assert not np.array_equal(out, views[0])
    buf = simplejpeg.encode_jpeg(views[0], quality=10, colorspace="RGB", colorsubsampling="420")
    assert buf[:2] == b"\xff\xd8"
    np.testing.assert_array_equal(out, simplejpeg.decode_jpeg(buf, colorspace="RGB", fastupsample=True))


def test_sampled_parameters_come_back(views):
    md = D.distort(views[:5], "md", 3, seed=0, keys=_keys(5))
    assert set(md.params) == {"blur_sigma", "motion_length", "noise_sigma", "jpeg_quality", "motion_angle"}
    assert np.all((md.params["motion_angle"] >= 0) & (md.params["motion_angle"] < 180))
    assert np.all(md.params["jpeg_quality"] == D.MD_JPEG_QUALITY[2])
    gb = D.distort(views[:5], "gb", 2, seed=0, keys=_keys(5))
    assert gb.params == {"blur_sigma": pytest.approx(np.full(5, D.GB_SIGMA[1], np.float32))}


def test_a_user_distortion_registers_like_the_built_ins(views):
    def invert(img, params, rng):
        shift = int(rng.integers(0, params["max_shift"] + 1))
        return (255 - np.roll(img, shift, axis=1)).astype(np.uint8), {"shift": shift}

    try:
        D.register_distortion(
            "invert", invert, [{"max_shift": 0}, {"max_shift": 8}], "negative", sampled=("shift",)
        )
        assert D.get_distortion("invert").param_names == ("max_shift", "shift")
        out = D.distort(views[:2], "invert", 1, seed=0, keys=_keys(2))
        np.testing.assert_array_equal(out.images, 255 - views[:2])
        assert out.params["shift"].tolist() == [0.0, 0.0]
        assert "invert" in D.table_markdown()
        with pytest.raises(MyRMBError, match="already registered"):
            D.register_distortion("invert", invert, [{"max_shift": 0}])
        # what a dataset file could not hold is refused here, not truncated by the writer or by validate
        with pytest.raises(MyRMBError, match="'inversion' is longer than the 8 bytes"):
            D.register_distortion("inversion", invert, [{"max_shift": 0}])
        with pytest.raises(MyRMBError, match="ASCII identifier"):
            D.register_distortion("invé", invert, [{"max_shift": 0}])
        with pytest.raises(MyRMBError, match="has 6 levels; a dataset holds 1 to 5"):
            D.register_distortion("inv6", invert, [{"max_shift": 0}] * 6)
        assert "inversion" not in D.DISTORTIONS and "inv6" not in D.DISTORTIONS
        # issue 52: a new type joins neither the paper preset, nor corrupt()'s common names, nor what a
        # file that predates recorded types is read as
        from myrmb_data.distortions.transforms import get_corruption_names
        from myrmb_data.store.schema import DEFAULT_PARAMS, LEGACY_TYPES
        from myrmb_data.tasks.presets import get_preset

        assert get_preset("paper").types == D.PAPER_TYPES == LEGACY_TYPES == tuple(get_corruption_names())
        assert "invert" in get_corruption_names("all") and "shift" not in DEFAULT_PARAMS
    finally:
        D.DISTORTIONS.pop("invert", None)


def test_bad_input_is_refused_clearly(views):
    with pytest.raises(MyRMBError, match="valid types: agn, gb, mb, jpeg, md"):
        D.distort(views[:1], "fog", 1, 0, _keys(1))
    for level in (0, 6, 2.5):
        with pytest.raises(MyRMBError, match=r"outside 1\.\.5"):
            D.distort(views[:1], "gb", level, 0, _keys(1))
    with pytest.raises(MyRMBError, match=r"shape \(2, 128, 128, 3\) dtype float32"):
        D.distort(views[:2].astype(np.float32), "gb", 1, 0, _keys(2))
    with pytest.raises(MyRMBError, match=r"shape \(128, 128, 3\) dtype uint8"):
        D.distort(views[0], "gb", 1, 0, _keys(1))
    with pytest.raises(MyRMBError, match="2 images but 1 keys"):
        D.distort(views[:2], "gb", 1, 0, _keys(1))


def test_the_dataset_card_prints_the_table():
    from myrmb_data.exports.card import update

    assert update(check=True), "run: myrmb card"
    card = (Path(__file__).parents[1] / "DATASET_CARD.md").read_text()
    assert D.table_markdown() in card


def test_show_distortions_draws_the_grid(tmp_path, run_cli):
    out = tmp_path / "grid.png"
    code, _, err = run_cli("show-distortions", "--out", out, "--task", "low", "--seed", "3")
    assert code == 0, err
    img = cv2.imread(str(out))
    assert img.shape[1] == 6 * 256  # the clean column, then levels 1-5
    # five rows of 256 px tiles, each captioned in 20 px lines, wrapped to the tile (issue 53: readable)
    assert 5 * (256 + 20) <= img.shape[0] <= 5 * (256 + 3 * 20) and (img.shape[0] - 5 * 256) % 20 == 0
    code, _, err = run_cli("show-distortions", "--out", out, "--task", "low", "--view", "side")
    assert code == 2 and "no view 'side'" in err
