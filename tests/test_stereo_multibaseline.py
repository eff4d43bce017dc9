"""Multi-baseline stereo with every cost, best-k and the two-view post-processing."""

import numpy as np
import pytest
from conftest import need_data
from PIL import Image

import mvrecon as mv
from mvrecon.evaluate.stereo import read_ground_truth, stereo_metrics
from mvrecon.stereo import match, multi_baseline
from mvrecon.stereo.multibaseline import BASELINE_COSTS


def _repeated_sequence(seed=3, views=5, true_d=3.0):
    """Views along a baseline of a 2-D texture that repeats every 9 pixels along x (plus image noise)."""
    rng = np.random.default_rng(seed)
    H, W = 40, 160
    tile = rng.random((H, 9))
    xs = np.arange(W + 80)
    scene = tile[:, xs % 9]
    imgs = []
    for j in range(views):
        shift = true_d * j
        img = np.stack([np.interp(np.arange(W) + 40 + shift, xs, row) for row in scene])
        imgs.append((img + 0.02 * rng.standard_normal((H, W))).astype(np.float32))
    return imgs, true_d


def test_multi_baseline_census_beats_its_own_two_view_run_on_repeated_texture():
    imgs, d = _repeated_sequence()
    inner = np.s_[5:-5, 45:-10]
    # the texture repeats every 9 pixels: at 4 steps (12 px) the two-view search finds 12 and 3 alike
    multi = multi_baseline(imgs, 0, 8, cost="census", fill_holes=True)
    two = multi_baseline([imgs[0], imgs[4]], 0, 32, step=1.0, cost="census", fill_holes=True) / 4
    good_multi = (np.abs(multi[inner] - d) < 0.25).mean()
    good_two = (np.abs(two[inner] - d) < 0.25).mean()
    assert good_multi > 0.95 and good_two < 0.8 * good_multi, (good_multi, good_two)


@pytest.mark.parametrize("cost", BASELINE_COSTS)
def test_every_cost_recovers_a_textured_plane_with_the_post_processing(cost):
    rng = np.random.default_rng(7)
    H, W, d = 30, 90, 1.5
    tex = rng.random((H, W + 40)).astype(np.float32)
    xs = np.arange(W + 40, dtype=np.float64)
    imgs = [np.stack([np.interp(np.arange(W) + 20 + j * d, xs, r) for r in tex]).astype(np.float32) for j in range(4)]
    disp = multi_baseline(imgs, 0, 4, cost=cost, fill_holes=True)
    assert np.isfinite(disp).all()
    assert np.median(np.abs(disp[5:-5, 5:-25] - d)) < 0.1, cost
    # an occluding strip in one view only: best-k drops that view
    imgs[3][:, 30:40] = 0.5
    sparse = multi_baseline(imgs, 0, 4, cost=cost)
    strip = sparse[5:-5, 32:38]
    assert (np.abs(strip[np.isfinite(strip)] - d) < 0.25).mean() > 0.9, cost


def test_post_processing_options():
    imgs, d = _repeated_sequence(views=4)
    imgs = [im.copy() for im in imgs]
    for im in imgs:
        im[:, 60:100] = 0.5  # a textureless band: flat costs, no unique minimum
    raw = multi_baseline(imgs, 0, 8, uniqueness=1.0, speckle_size=0)
    checked = multi_baseline(imgs, 0, 8)
    assert np.isfinite(raw).all() and np.isfinite(checked[:, 70:90]).mean() < 0.5
    assert np.isfinite(multi_baseline(imgs, 0, 8, fill_holes=True)).all()
    for bad, message in ((dict(uniqueness=0), "uniqueness"), (dict(speckle_size=-1), "speckle_size")):
        with pytest.raises(mv.InputError, match=message):
            multi_baseline(imgs, 0, 8, **bad)


def test_default_beats_two_view_bm_on_the_2001_sets():
    root = need_data("middlebury-stereo-2001")
    # the defaults were chosen on sawtooth; barn1 and bull are held out
    for name, ratio in (("barn1", 0.85), ("bull", 0.85)):
        ims = [np.asarray(Image.open(root / name / f"im{i}.ppm")) for i in range(9)]
        gt = read_ground_truth(root / name / "disp2.pgm", 8)
        nd = int(np.ceil(np.nanmax(gt) / 16 + 1) * 16)
        bm = stereo_metrics(match(ims[2], ims[6], nd, "bm", fill_holes=True), gt)["bad1_nonocc"]
        mb = stereo_metrics(4 * multi_baseline(ims, 2, nd / 4, fill_holes=True), gt)["bad1_nonocc"]
        assert mb <= ratio * bm, (name, mb, bm)
