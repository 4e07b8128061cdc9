"""MultiViewPhotometricJitter: each step against its closed form, per-view draws, targets."""
import numpy as np
import pytest

from mvsdet.datasets.transforms import MultiViewPhotometricJitter

OFF = dict(brightness=0, contrast=0, saturation=0, hue=0, blur_prob=0, noise_std=0)
NONE = dict(brightness=1.0, contrast=1.0, saturation=1.0, hue=0.0, blur_sigma=0.0,
            noise_std=0.0)


def _img(seed=0, h=24, w=32):
    return np.random.default_rng(seed).integers(30, 220, (h, w, 3)).astype(np.uint8)


def test_each_step_against_its_closed_form():
    apply = MultiViewPhotometricJitter.apply
    img = _img()
    assert np.array_equal(apply(img, NONE), img)  # all factors neutral: the image as it was
    # brightness scales every value
    got = apply(img, dict(NONE, brightness=1.2)).astype(int)
    assert np.abs(got - np.clip(np.rint(img * 1.2), 0, 255)).max() <= 1
    # contrast about the mean grey keeps the mean grey
    grey = lambda x: x.astype(float) @ [0.299, 0.587, 0.114]  # noqa: E731
    low = apply(img, dict(NONE, contrast=0.5))
    assert abs(grey(low).mean() - grey(img).mean()) < 0.6 and grey(low).std() < grey(img).std()
    # saturation 0 is the grey image itself: three equal channels
    g = apply(img, dict(NONE, saturation=0.0)).astype(int)
    assert np.abs(g - g[..., :1]).max() <= 1 and np.abs(g[..., 0] - grey(img)).max() <= 1
    # a third of a turn of hue takes pure red to pure green, green to blue
    rgb = np.zeros((1, 2, 3), np.uint8)
    rgb[0, 0, 0] = rgb[0, 1, 1] = 255
    turned = apply(rgb, dict(NONE, hue=1 / 3)).astype(int)
    assert np.abs(turned - [[[0, 255, 0], [0, 0, 255]]]).max() <= 1
    # blur keeps a flat image flat and an impulse's total (away from the border)
    flat = np.full((16, 16, 3), 100, np.uint8)
    assert np.array_equal(apply(flat, dict(NONE, blur_sigma=1.0)), flat)
    dot = np.full((21, 21, 3), 50, np.uint8)
    dot[10, 10] = 250
    b = apply(dot, dict(NONE, blur_sigma=1.0)).astype(float)
    assert b[10, 10, 0] < 150 and abs((b - 50).sum() - 3 * 200) < 3 * 200 * 0.05
    # noise of standard deviation 10 grey levels, on a mid-grey image
    np.random.seed(1)
    mid = np.full((64, 64, 3), 128, np.uint8)
    n = apply(mid, dict(NONE, noise_std=10.0)).astype(float) - 128
    assert abs(n.mean()) < 0.5 and abs(n.std() - 10) < 0.5


def test_draws_per_view_or_per_scene_and_targets():
    img = _img()
    res = lambda: dict(img=[img.copy() for _ in range(3)], target_img=[img.copy()])  # noqa: E731
    np.random.seed(0)
    per_view = MultiViewPhotometricJitter(noise_std=0)(res())
    assert not np.array_equal(per_view['img'][0], per_view['img'][1])
    assert np.array_equal(per_view['target_img'][0], img)  # targets kept by default
    np.random.seed(0)
    again = MultiViewPhotometricJitter(noise_std=0)(res())
    assert all(np.array_equal(a, b) for a, b in zip(again['img'], per_view['img']))  # seeded
    np.random.seed(0)
    scene = MultiViewPhotometricJitter(noise_std=0, blur_prob=0, per_view=False)(res())
    assert all(np.array_equal(scene['img'][0], x) for x in scene['img'][1:])
    assert not np.array_equal(scene['img'][0], img)
    np.random.seed(0)
    with_t = MultiViewPhotometricJitter(targets=True)(res())
    assert not np.array_equal(with_t['target_img'][0], img)
    off = MultiViewPhotometricJitter(**OFF)(res())
    assert all(np.array_equal(x, img) for x in off['img'])
    never = MultiViewPhotometricJitter(prob=0.0)(res())
    assert all(np.array_equal(x, img) for x in never['img'])


@pytest.mark.parametrize('kw, match', [(dict(brightness=1.5), 'brightness must be in'),
                                       (dict(prob=2), 'prob must be in'),
                                       (dict(hue=-0.1), 'hue must be in'),
                                       (dict(blur_sigma=(1.0, 0.5)), 'blur_sigma must be')])
def test_bad_arguments_are_named(kw, match):
    with pytest.raises(ValueError, match=match):
        MultiViewPhotometricJitter(**kw)
