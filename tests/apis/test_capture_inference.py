"""tools/infer.py and mvsdet.apis on SynthRooms scenes the tests export themselves, as a
transforms.json, a posed-images folder and an ARKitScenes-style folder, in a world moved by a
rigid transform: the boxes map back onto the test path's, the alignment estimate's errors are
small, and bad captures are refused with one line naming what is wrong."""
import json
import os
import os.path as osp
import subprocess
import sys

import cv2
import numpy as np
import pytest

from mvsdet.apis import inference_capture, init_detector, load_capture
from mvsdet.apis.alignment import alignment_errors
from mvsdet.data_tools.capture_export import (corners_in_aligned_frame, export_arkitscenes,
                                              export_posed_images, export_transforms_json,
                                              match_boxes, rigid_move, scene_from_info,
                                              reference_boxes)

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))
CONFIG = osp.join(ROOT, 'configs/mvsdet/mvsdet_tiny_synthrooms.py')
CKPT = osp.join(ROOT, 'checkpoints/mvsdet_tiny_synthrooms.pth')


def _scene(tiny_split, i=0):
    return scene_from_info(tiny_split[0], tiny_split[1], i)


EXPORTS = dict(transforms_json=export_transforms_json, posed_images=export_posed_images,
               arkitscenes=export_arkitscenes)


def test_transforms_json_uses_opengl_camera_axes(tiny_split, tmp_path):
    """An independent check of the export's convention: the camera looks along -z of its
    transform_matrix (OpenGL), so the room's centre, in front of every camera, has negative z in
    each camera's frame; and the reader turns that back into OpenCV's +z."""
    scene = _scene(tiny_split)
    path = export_transforms_json(scene, np.eye(4), str(tmp_path / 'c'))
    centre = scene['c2w_aligned'][:, :3, 3].mean(0) + np.array([0, 0, -0.3])
    for fr in json.load(open(path))['frames']:
        gl = np.asarray(fr['transform_matrix'])
        assert (np.linalg.inv(gl) @ np.append(centre, 1))[2] < 0
    cap = load_capture(path)
    np.testing.assert_allclose(cap.cam2world, scene['c2w_aligned'], atol=1e-9)


@pytest.fixture(scope='module')
def release():
    return init_detector(CONFIG, CKPT)


@pytest.mark.parametrize('kind', sorted(EXPORTS))
def test_given_alignment_reproduces_the_test_path_exactly(release, tiny_split, tmp_path, kind):
    """With the exact world -> axis-aligned transform as --align, every reader's capture gives the
    test path's boxes to float rounding (the readers, the camera conventions and the mapping back
    are exact): corners within 1e-3 m."""
    scene = _scene(tiny_split)
    T = rigid_move(130.0, 4.0, [2.0, -1.5, 0.6])
    cap = load_capture(EXPORTS[kind](scene, T, str(tmp_path / kind)))
    assert cap.kind == kind and len(cap) == 12
    res = inference_capture(release, cap, align=np.linalg.inv(T), score_thr=0.0)
    ref = reference_boxes(release, scene)
    assert len(res['boxes']) == len(ref[0]) > 0
    got = corners_in_aligned_frame(res, T)
    np.testing.assert_allclose(got, ref[0], atol=1e-3)
    assert [b['label_index'] for b in res['boxes']] == ref[1].tolist()


@pytest.mark.parametrize('kind,yaw,tilt', [('transforms_json', 30.0, 3.0),
                                           ('posed_images', 130.0, -4.0),
                                           ('arkitscenes', -75.0, 2.0)])
def test_auto_alignment_maps_back_onto_the_test_path(release, tiny_split, tmp_path, kind, yaw,
                                                     tilt):
    """--align auto: gravity within 2 degrees, the walls within 2 degrees (modulo 90), the floor
    within 0.15 m; and the boxes, mapped back, lie on the test path's boxes in the frame the
    estimate chose (the axis alignment turned by the same multiple of 90 degrees, an equally valid
    Manhattan frame): each reference box above 0.1 has a same-class box within 0.25 m (centre),
    the median within 0.1 m. Why these tolerances: a residual rotation of e degrees moves a
    point 3 m away by 0.052 e m and a floor error shifts the 0.2 m-tall voxels, so a box moves by
    about a voxel (0.16 m) at the errors measured here; the detector is not rotation-equivariant,
    so the comparison is in the same 90-degree frame."""
    scene = _scene(tiny_split, 1)  # the scene with the most boxes the release is sure of
    T = rigid_move(yaw, tilt, [-3.0, 1.0, 0.4])
    cap = load_capture(EXPORTS[kind](scene, T, str(tmp_path / kind)))
    res = inference_capture(release, cap, align='auto', score_thr=0.0)
    up_err, yaw_err, floor_err, k = alignment_errors(res['alignment'], T)
    assert up_err < 2.0 and yaw_err < 2.0 and abs(floor_err) < 0.15, (up_err, yaw_err, floor_err)
    assert k == int(np.round(yaw / 90)) % 4  # the frame closest to the input's own axes
    Rk = np.eye(4)
    c, s = np.cos(np.radians(90 * k)), np.sin(np.radians(90 * k))
    Rk[:2, :2] = [[c, -s], [s, c]]
    ref = reference_boxes(release, scene, Rk)
    keep = ref[2] > 0.1
    assert keep.sum() >= 10
    got = corners_in_aligned_frame(res, T)
    dist, _ = match_boxes((ref[0][keep], ref[1][keep], None),
                     (got, np.array([b['label_index'] for b in res['boxes']])))
    assert (dist < 0.25).all() and np.median(dist) < 0.1, dist


def test_alignment_estimates_alone(release, tiny_split, tmp_path):
    """The gravity and wall estimates on every scene of the tiny split, each in a world moved by
    another yaw and tilt: the errors stay under 2 degrees, the floor's under 0.2 m
    (tools/analysis_tools/benchmark_alignment.py measures them over val scenes)."""
    errs = []
    for i, (yaw, tilt) in enumerate([(17.0, 5.0), (-140.0, 2.5), (95.0, 4.0), (-20.0, 1.0)]):
        scene = _scene(tiny_split, i)
        T = rigid_move(yaw, tilt, [1.0, 2.0, -0.5])
        cap = load_capture(export_transforms_json(scene, T, str(tmp_path / str(i))))
        res = inference_capture(release, cap, align='auto', score_thr=0.5)
        errs.append(alignment_errors(res['alignment'], T)[:3])
    errs = np.array(errs)
    assert errs[:, 0].max() < 2.0 and errs[:, 1].max() < 2.0, errs
    assert np.abs(errs[:, 2]).max() < 0.2, errs


def test_outputs_and_the_tool(release, tiny_split, tmp_path):
    """tools/infer.py: one line per output, boxes.json in the documented layout, boxes.ply with
    8 vertices and 12 edges per box, pictures."""
    from plyfile import PlyData
    scene = _scene(tiny_split, 1)
    T = rigid_move(60.0, 3.0, [0.5, 0.5, 0.5])
    src = export_transforms_json(scene, T, str(tmp_path / 'cap'))
    out = tmp_path / 'out'
    r = subprocess.run([sys.executable, osp.join(ROOT, 'tools/infer.py'), CONFIG, CKPT, src,
                        '--out-dir', str(out), '--score-thr', '0.2'],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    written = [ln.split('wrote ', 1)[1] for ln in r.stdout.splitlines() if 'wrote ' in ln]
    assert sorted(osp.basename(p) for p in written) == ['bev.png', 'boxes.json', 'boxes.ply',
                                                        'depth.png', 'views.png']
    assert 'loading views: 12/12' in r.stdout
    res = json.loads((out / 'boxes.json').read_text())
    assert len(res['classes']) == 18 and np.asarray(res['align']).shape == (4, 4)
    assert res['boxes'] and all(b['score'] > 0.2 and b['label'] in res['classes']
                                for b in res['boxes'])
    for b in res['boxes']:
        assert len(b['center']) == 3 and len(b['size']) == 3 and np.shape(b['corners_world']) \
            == (8, 3)
        # the corners in the world are the box (centre, size, yaw) moved by inv(align)
        c = np.array(b['corners_world']) @ np.asarray(res['align'])[:3, :3].T + \
            np.asarray(res['align'])[:3, 3]
        np.testing.assert_allclose(c.mean(0), b['center'], atol=1e-4)
    ply = PlyData.read(str(out / 'boxes.ply'))
    n = len(res['boxes'])
    assert ply['vertex'].count == 8 * n and ply['edge'].count == 12 * n
    v = np.stack([ply['vertex'][k] for k in 'xyz'], 1).reshape(n, 8, 3)
    np.testing.assert_allclose(v, [b['corners_world'] for b in res['boxes']], atol=1e-5)
    for name in ('views.png', 'bev.png', 'depth.png'):
        assert cv2.imread(str(out / name)) is not None
    assert not [p for p in os.listdir(out) if p.startswith('.tmp')]


def _infer(*args):
    return subprocess.run([sys.executable, osp.join(ROOT, 'tools/infer.py'), CONFIG, CKPT,
                           *args], capture_output=True, text=True, cwd=ROOT)


def _one_line(r, *needles):
    assert r.returncode == 2, (r.returncode, r.stdout[-2000:], r.stderr[-2000:])
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith('infer.py: error:') and 'Traceback' not in r.stderr, r.stderr[-2000:]
    for n in needles:
        assert n in last, (n, last)


def test_bad_captures_are_refused(release, tiny_split, tmp_path):
    """Each bad capture is an error naming the file or field (through the tool: one line, exit
    2); nothing is written."""
    scene = _scene(tiny_split)
    T = rigid_move(10.0, 0.0, [0, 0, 0])
    # a missing frame
    src = export_transforms_json(scene, T, str(tmp_path / 'a'))
    d = json.load(open(src))
    d['frames'][3]['file_path'] = 'nowhere.jpg'
    json.dump(d, open(src, 'w'))
    with pytest.raises(FileNotFoundError, match=r'frames\[3\].*nowhere\.jpg does not exist'):
        load_capture(src)
    # an unreadable frame
    (tmp_path / 'a' / 'broken.jpg').write_bytes(b'not an image')
    d['frames'][3]['file_path'] = 'broken.jpg'
    json.dump(d, open(src, 'w'))
    with pytest.raises(ValueError, match=r'broken\.jpg is not a readable image'):
        load_capture(src)
    # a transforms.json without intrinsics
    d = json.load(open(export_transforms_json(scene, T, str(tmp_path / 'b'))))
    for k in ('fl_x', 'fl_y'):
        d.pop(k)
    json.dump(d, open(tmp_path / 'b' / 'transforms.json', 'w'))
    with pytest.raises(ValueError, match=r'frames\[0\]: no intrinsics: expected fl_x'):
        load_capture(str(tmp_path / 'b'))
    # a pose that is not rigid
    posed = export_posed_images(scene, T, str(tmp_path / 'c'))
    P = np.loadtxt(osp.join(posed, '00004.txt'))
    P[:3, :3] *= 1.2
    np.savetxt(osp.join(posed, '00004.txt'), P)
    with pytest.raises(ValueError, match=r'00004\.txt: the camera-to-world pose is not rigid'):
        load_capture(posed)
    # frames of different sizes sharing one intrinsic matrix
    posed = export_posed_images(scene, T, str(tmp_path / 'd'))
    os.unlink(osp.join(posed, '00002.jpg'))
    cv2.imwrite(osp.join(posed, '00002.jpg'), np.zeros((60, 80, 3), np.uint8))
    with pytest.raises(ValueError, match='frames of different sizes .*per-frame intrinsics'):
        load_capture(posed)
    # fewer than 2 views
    one = tmp_path / 'e'
    one.mkdir()
    for f in ('00000.jpg', '00000.txt', 'intrinsic.txt'):
        os.symlink(osp.join(str(tmp_path / 'd'), f), one / f)
    with pytest.raises(ValueError, match='1 usable view.*at least 2'):
        load_capture(str(one))
    # poses in millimetres: not metric, unless --scale says how to convert them
    mm_src = export_transforms_json(scene, T, str(tmp_path / 'f'))
    d = json.load(open(mm_src))
    for fr in d['frames']:
        for row in range(3):
            fr['transform_matrix'][row][3] *= 1000
    json.dump(d, open(mm_src, 'w'))
    cap = load_capture(mm_src)
    with pytest.raises(ValueError, match='scale: .*--scale'):
        inference_capture(release, cap)
    assert inference_capture(release, cap, scale=0.001, align='none')['boxes'] is not None
    out = tmp_path / 'out'
    _one_line(_infer(mm_src, '--out-dir', str(out)), 'scale', '--scale')
    assert not out.exists()
