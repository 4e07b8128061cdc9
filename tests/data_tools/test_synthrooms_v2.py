"""SynthRooms v2 against independent references: the template contract checked by brute force,
cast shadows against exact shadow rays, cameras against the rendered parts, and the style
families' separation read back from generated splits."""
import math
import pickle
import subprocess
import sys

import numpy as np
import pytest
import torch

from mvsdet.classes import SHAPES
from mvsdet.data_tools import synthrooms as v1
from mvsdet.data_tools import synthrooms_v2 as v2
from mvsdet.data_tools.synthrooms_templates import VARIANTS, template_choices


def _all_templates():
    """(id, template key, fn) for v1's templates and every variant."""
    out = [(k, k, f) for k, f in v1.TEMPLATES.items()]
    for key, (ind, ood) in VARIANTS.items():
        out += [(f.__name__[3:], key, f) for f in ind + ood]
    return out


@pytest.mark.parametrize('key,fn', [t[1:] for t in _all_templates()], ids=[t[0] for t in _all_templates()])
def test_templates_span_exactly_their_box(key, fn):
    rng = np.random.default_rng(0)
    means = [SHAPES[c][1] for c in SHAPES if SHAPES[c][0] == key]
    for mean in means:
        for _ in range(5):  # the proportions v2 draws, at both ends
            d = np.array(mean) * rng.uniform(0.7, 1.3, 3)
            parts = fn(d, rng)
            c = np.array([p[0] for p in parts])
            h = np.array([p[1] for p in parts])
            assert (h >= 0).all() and all(0 <= p[2] <= 4 for p in parts)
            lo, hi = (c - h).min(0), (c + h).max(0)
            # v1's sink tap stands 0.1 mm proud of its box, hence the tolerance
            np.testing.assert_allclose(lo, [-d[0] / 2, -d[1] / 2, 0], atol=2e-4)
            np.testing.assert_allclose(hi, [d[0] / 2, d[1] / 2, d[2]], atol=2e-4)


def _names(fns):
    return {f.__name__[3:] for f in fns}


def test_ood_family_shares_nothing_with_v2():
    a, b = v2.FAMILIES['id'], v2.FAMILIES['ood']
    tex = lambda f: set().union(*f['textures'].values())  # noqa: E731
    assert not tex(a) & tex(b)
    assert not set(a['lights']) & set(b['lights'])
    assert not set(a['clutter']) & set(b['clutter'])
    for t in v1.TEMPLATES:
        assert _names(template_choices(t, 'ood')) and not (
            _names(template_choices(t, 'id')) & _names(template_choices(t, 'ood')))


@pytest.mark.parametrize('which,family', [('tiny_split_v2', 'id'), ('tiny_split_ood', 'ood')])
def test_generated_scenes_draw_only_from_their_family(which, family, request):
    root, info_path = request.getfixturevalue(which)
    with open(info_path, 'rb') as f:
        info = pickle.load(f)
    fam = v2.FAMILIES[family]
    templates = set().union(*(_names(template_choices(t, family)) for t in v1.TEMPLATES))
    for s in info['data_list']:
        r = s['synthrooms_style']
        assert set(r['textures']) <= set().union(*fam['textures'].values())
        assert r['lights'] in fam['lights']
        assert set(r['clutter']) <= set(fam['clutter']) and r['clutter']
        assert set(r['templates']) <= templates
        assert r['room'] in v2.ROOM_KINDS and r['camera'] in v2.CAMERA_PATHS


def test_a_few_frames_render_as_in_the_full_scene():
    full = v1.generate_scene(5, 2, 6, image_size=(60, 80), style='v2')
    few = v1.generate_scene(5, 2, 6, image_size=(60, 80), frames=[1, 4], style='v2')
    assert np.array_equal(few['rgb'], full['rgb'][[1, 4]])
    assert np.array_equal(few['depth'], full['depth'][[1, 4]])


def _exact_lit(scene, light, pts):
    """Brute force: is the segment point -> light free of every part? float64 slab tests."""
    C = scene.part_center.double().numpy()
    Hh = scene.part_half.double().numpy()
    yaw = scene.part_yaw.double().numpy()
    d = light[None] - pts  # (P, 3), the segment is pts + s d, s in (0, 1)
    lit = np.ones(len(pts), bool)
    for q in range(len(C)):
        c, s = math.cos(yaw[q]), math.sin(yaw[q])
        R = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])  # room -> part
        o, dl = (pts - C[q]) @ R.T, d @ R.T
        with np.errstate(divide='ignore', invalid='ignore'):
            t1, t2 = (-Hh[q] - o) / dl, (Hh[q] - o) / dl
        tmin = np.nanmax(np.minimum(t1, t2), 1)
        tmax = np.nanmin(np.maximum(t1, t2), 1)
        # a hit strictly between the surface (a few mm off) and the light blocks it
        lit &= ~((tmax > tmin) & (tmin > 0.01) & (tmin < 1 - 1e-3) & (tmax > 0.01))
    return lit


def test_shadows_agree_with_exact_shadow_rays():
    rs = v2.scene_streams(3, 4)
    style = v2.get_style('v2')
    scene = v2.build_scene(rs, 'aligned', style)
    poses, _ = v2.sample_trajectory(rs['cameras'], scene, 4, style)
    K = torch.tensor([[60., 0, 39.5], [0, 60, 29.5], [0, 0, 1]], dtype=torch.float64)
    maps, faces = v2.shadow_maps(scene)
    agree = checked = shadowed = found = 0
    for pose in poses:
        srf = v1.surface_at(scene, *v1.cast_rays(scene, K, pose, 60, 80))
        P = srf['pts'].reshape(-1, 3)
        n = srf['normal'].reshape(-1, 3)
        for li, light in enumerate(scene.lights[:, :3]):
            to_l = light[None] - P
            cos = (to_l * n).sum(-1) / to_l.norm(dim=-1)
            vis = v2.shadow_lookup(maps[li:li + 1], faces[li:li + 1], P, cos[None])[0].numpy()
            exact = _exact_lit(scene, light.double().numpy(), P.double().numpy())
            sure = (cos.numpy() > 0.3) & ((vis == 0) | (vis == 1))  # outside the penumbra
            agree += ((vis[sure] == 1) == exact[sure]).sum()
            checked += sure.sum()
            shadowed += (~exact[sure]).sum()
            found += ((vis[sure] == 0) & ~exact[sure]).sum()
    print(checked, shadowed, agree / checked, found / shadowed)
    assert checked > 5000 and shadowed > 500, (checked, shadowed)
    # both ways: lit points are lit and shadowed points are shadowed
    assert agree / checked > 0.97 and found / shadowed > 0.9, (agree / checked, found / shadowed)


def _aabb_distance(p, lo, hi):
    return np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0), axis=-1)


def test_cameras_keep_clear_of_every_part_and_vary_their_paths():
    style = v2.get_style('v2')
    kinds = set()
    for index in range(12):
        rs = v2.scene_streams(21, index)
        scene = v2.build_scene(rs, 'aligned', style)
        poses, kind = v2.sample_trajectory(rs['cameras'], scene, 30, style)
        kinds.add(kind)
        eye = poses[:, :3, 3].numpy()
        assert (eye[:, 2] >= 1.0 - 1e-9).all() and (eye[:, 2] <= 1.8 + 1e-9).all()
        assert (np.abs(eye[:, :2]) <= scene.room[:2] / 2 - 0.25 + 1e-9).all()
        R = v1.geometry.yaw_rotation(scene.part_yaw.double()).numpy()
        for q in range(len(scene.part_center)):  # the rendered parts, not the placement boxes
            local = (eye - scene.part_center[q].double().numpy()) @ R[q]
            h = scene.part_half[q].double().numpy()
            assert _aabb_distance(local, -h, h).min() > 0.2, (index, kind, q)
        right = poses[:, :3, 0].numpy()  # roll tilts the camera's x axis: a few degrees
        assert np.abs(right[:, 2]).max() < 0.12 and np.abs(right[:, 2]).max() > 0.005
    assert kinds == set(v2.CAMERA_PATHS)


def test_clutter_and_architecture_are_never_annotated():
    g = v1.generate_scene(2, 0, 10, image_size=(60, 80), style='ood')
    inst = g['scene'].part_inst
    assert (inst == -1).sum() > 3, 'an ood scene holds clutter'
    assert set(np.unique(g['inst'])) <= {-1} | set(range(len(g['scene'].objects)))
    assert len(g['boxes']) == len(g['keep']) and g['record']['clutter']


def test_items_off_fall_back_to_v1_behaviour():
    g = v1.generate_scene(4, 1, 6, image_size=(60, 80), style='v2', items=())
    r = g['record']
    assert r['lights'] == 'v1' and r['camera'] == 'v1' and r['room'] == 'box' and not r['clutter']
    assert set(r['textures']) <= {'noise', 'stripes', 'tiles', 'plain'}
    assert set(r['templates']) <= set(v1.TEMPLATES)


def test_kelvin_rgb_runs_from_warm_to_cool():
    warm, white, cool = (v2.kelvin_rgb(k) for k in (2700, 5500, 9000))
    assert warm[0] > warm[1] > warm[2]
    assert cool[2] > cool[1] > cool[0]
    np.testing.assert_allclose(white, 1.0, atol=1e-12)
    # the softened cast is the full one to the power 0.6 (Planck's ratio is a closed form)
    full = v2.kelvin_rgb(2700, strength=1.0)
    np.testing.assert_allclose(warm, full ** 0.6, rtol=1e-12)


def test_create_data_refuses_items_with_v1(tmp_path):
    cmd = [sys.executable, 'tools/create_data.py', 'synthrooms', '--out-dir', str(tmp_path),
           '--split', 'x', '--num-scenes', '1', '--views-per-scene', '2', '--seed', '0']
    r = subprocess.run(cmd + ['--style', 'v1', '--style-items', 'light'], capture_output=True,
                       text=True)
    assert r.returncode == 2 and '--style-items needs --style v2 or ood' in r.stderr
    r = subprocess.run(cmd + ['--style', 'v2', '--style-items', 'lights'], capture_output=True, text=True)
    assert r.returncode == 2 and 'unknown items' in r.stderr
    assert not list(tmp_path.iterdir())


def test_ambient_occlusion_darkens_edges_not_faces_parallel_to_a_wall():
    scene = v2.build_scene(v2.scene_streams(1, 0), 'aligned', v2.get_style('v2'))
    scene.footprints = torch.zeros(0, 4)
    Lx, Ly, Lz = scene.room
    # a part face 3 cm off the -x wall and facing the room; a floor point 3 cm from that wall
    pts = torch.tensor([[[-Lx / 2 + 0.03, 0., 1.3], [-Lx / 2 + 0.03, 0., 0.]]])
    srf = dict(pts=pts, normal=torch.tensor([[[1., 0, 0], [0, 0, 1.]]]),
               is_part=torch.tensor([[True, False]]), face=torch.tensor([[0, 4]]))
    ao = v2.ambient_occlusion(scene, srf)[0]
    # closed form: the floor point meets the walls at edges (the -x one 3 cm away)
    far = sum(math.exp(-d / 0.22) for d in (Lx - 0.03, Ly / 2, Ly / 2))  # the ceiling: parallel
    assert abs(float(ao[1]) - (1 - 0.3 * (math.exp(-0.03 / 0.22) + far))) < 1e-5
    # the face parallel to the wall: only the floor and ceiling planes, 1.3 m and more away
    assert float(ao[0]) > 0.99


@pytest.mark.parametrize('item', ['materials', 'light', 'sensor', 'cameras', 'clutter'])
def test_one_item_leaves_the_other_aspects_as_they_were(item):
    """Each aspect draws from its own stream: the same room and objects with the item on or off."""
    def layout(items):
        scene = v2.build_scene(v2.scene_streams(6, 3), 'aligned', v2.get_style('v2', items))
        return scene.room.tolist(), [(o['name'], o['center'].tolist(), o['dims'].tolist())
                                     for o in scene.objects], scene
    room0, objects0, s0 = layout(())
    room1, objects1, s1 = layout((item,))
    assert room0 == room1 and objects0 == objects1 and objects0
    if item != 'materials':  # the materials of the room and objects too
        n = 6 + 5 * len(objects0)
        assert torch.equal(s0.materials.color1[:n], s1.materials.color1[:n])
