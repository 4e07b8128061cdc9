"""mvsdet.geometry against closed forms and brute force."""
import math

import numpy as np
import torch

from mvsdet import geometry


def _random_pose(g: torch.Generator) -> torch.Tensor:
    eye = torch.rand(3, generator=g, dtype=torch.float64) * 4 - 2
    target = eye + torch.randn(3, generator=g, dtype=torch.float64)
    return geometry.look_at(eye[None], target[None])[0]


def test_project_points_inverts_depth_to_points():
    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[[70., 0, 39.5], [0, 65, 30.2], [0, 0, 1]]], dtype=torch.float64)
    pose = _random_pose(g)[None]
    h, w = 6, 8
    depth = torch.rand(1, h, w, generator=g, dtype=torch.float64) * 4 + 0.3
    pts = geometry.depth_to_points(depth, K, pose).reshape(-1, 3)
    uv, z = geometry.project_points(pts, geometry.projection_matrices(K, pose))
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64),
                          torch.arange(w, dtype=torch.float64), indexing='ij')
    torch.testing.assert_close(uv[0], torch.stack([u.reshape(-1), v.reshape(-1)], -1))
    torch.testing.assert_close(z[0], depth.reshape(-1))


def test_cube_face_poses_look_along_the_axes():
    faces = geometry.cube_face_poses(torch.tensor([0.3, -1.0, 2.0], dtype=torch.float64))
    R = faces[:, :3, :3]
    eye3 = torch.eye(3, dtype=torch.float64).expand(6, 3, 3)
    torch.testing.assert_close(R.transpose(1, 2) @ R, eye3)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(6, dtype=torch.float64))
    for f in range(6):
        want = torch.zeros(3, dtype=torch.float64)
        want[f // 2] = -1.0 if f % 2 else 1.0
        torch.testing.assert_close(R[f, :, 2], want)  # the camera's z is its view direction
    torch.testing.assert_close(faces[:, :3, 3], torch.tensor([0.3, -1.0, 2.0],
                                                             dtype=torch.float64).expand(6, 3))


def test_cube_map_project_matches_projecting_into_every_face():
    """Brute force: project into all six faces with the pinhole model; the face chosen must see
    the point inside its square, at the same texel and depth."""
    g = torch.Generator().manual_seed(1)
    size = 32
    center = torch.tensor([0.5, -0.2, 1.1], dtype=torch.float64)
    faces = geometry.cube_face_poses(center)
    pts = center + torch.randn(4000, 3, generator=g, dtype=torch.float64) * 2
    face, uv, depth = geometry.cube_map_project(pts, faces, size)

    K = geometry.cube_face_intrinsics(size).expand(6, 3, 3)
    all_uv, all_z = geometry.project_points(pts, geometry.projection_matrices(K, faces))
    idx = torch.arange(len(pts))
    torch.testing.assert_close(uv, all_uv[face, idx])
    torch.testing.assert_close(depth, all_z[face, idx])
    assert (depth > 0).all()
    assert ((uv >= -0.5 - 1e-9) & (uv <= size - 0.5 + 1e-9)).all()
    # the face is the one whose view direction is closest to the point's direction
    rel = torch.nn.functional.normalize(pts - center, dim=-1)
    assert torch.equal(face, (rel @ faces[:, :3, 2].T).argmax(1))
    # and each face's square holds what it sees: a 90-degree field of view
    half = torch.atan2((uv - (size - 1) / 2).abs(), torch.tensor(size / 2, dtype=torch.float64))
    assert (half <= math.pi / 4 + 1e-9).all()


def test_transform_points_against_homogeneous_coordinates():
    g = torch.Generator().manual_seed(1)
    T = _random_pose(g)
    T[:3, :3] *= 1.5  # an affine map too: no rigid-only shortcut may be taken
    pts = torch.randn(4, 7, 3, generator=g, dtype=torch.float64)
    hom = torch.cat([pts, torch.ones(4, 7, 1, dtype=torch.float64)], -1)
    want = (hom @ T.T)[..., :3]
    torch.testing.assert_close(geometry.transform_points(pts, T), want)
    np.testing.assert_allclose(geometry.transform_points(pts.numpy(), T.numpy()), want.numpy(),
                               rtol=1e-12, atol=1e-12)
    back = geometry.transform_points(geometry.transform_points(pts, T), torch.linalg.inv(T))
    torch.testing.assert_close(back, pts)
