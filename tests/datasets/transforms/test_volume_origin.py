"""VolumeOrigin against closed forms: the mean camera centre, or the mean point a fixed distance
along the optical axes."""
import numpy as np
import pytest
import torch

from mvsdet import geometry
from mvsdet.datasets.transforms.volume_origin import VolumeOrigin


def _sweep():
    """Cameras on a 1 m line 0.5 m in front of the x = -3 wall, panning +-40 degrees about +x."""
    eye = np.stack([np.full(5, -2.5), np.linspace(-0.5, 0.5, 5), np.full(5, 1.4)], 1)
    yaw = np.radians(np.linspace(-40, 40, 5))
    target = eye + np.stack([np.cos(yaw), np.sin(yaw), np.zeros(5)], 1)
    c2w = geometry.look_at(torch.as_tensor(eye), torch.as_tensor(target)).numpy()
    return c2w, eye, yaw


def test_cameras_and_views_centres():
    c2w, eye, yaw = _sweep()
    cams = VolumeOrigin(z_center=1.6)(dict(cam2world=c2w.astype(np.float32)))['origin']
    np.testing.assert_allclose(cams, [-2.5, 0.0, 1.6], atol=1e-6)
    views = VolumeOrigin(z_center=1.6, center='views', view_distance=2.0)(
        dict(cam2world=c2w.astype(np.float32)))['origin']
    # closed form: the mean of eye + 2 (cos yaw, sin yaw); the axes are level, so z stays 1.6
    want_x = -2.5 + 2.0 * np.cos(yaw).mean()
    np.testing.assert_allclose(views, [want_x, 0.0, 1.6], atol=1e-5)
    assert views[0] > -1.0  # off the wall, towards the room the sweep looks at


def test_bad_center_is_refused():
    with pytest.raises(ValueError, match="center must be 'cameras' or 'views'"):
        VolumeOrigin(center='boxes')
