"""A SynthRooms (or any converted) scene written as a user's capture, in a world moved by a rigid
transform: the inputs ``tools/infer.py`` reads, for its tests and its alignment benchmark. Each
writer follows the format's own convention (docs/infer.md), not this project's info file."""
import json
import os
import os.path as osp
import pickle

import cv2
import numpy as np
import torch

from ..geometry import transform_points


def rigid_move(yaw_deg, tilt_deg, offset):
    """A world move (4, 4): a yaw about z (degrees), then a tilt about a horizontal axis, then
    an offset (metres)."""
    y, t = np.radians(yaw_deg), np.radians(tilt_deg)
    Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    a = np.array([np.cos(0.7), np.sin(0.7), 0.0])
    Rt = cv2.Rodrigues(a * t)[0]
    T = np.eye(4)
    T[:3, :3] = Rt @ Rz
    T[:3, 3] = offset
    return T


def scene_from_info(root, info_path, i=0):
    """Scene ``i`` of an info file under ``root``: the frames as a user would have them, in the
    axis-aligned frame. -> dict root, info (the entry), metainfo, imgs (absolute paths), K (F, 3,
    3), c2w_aligned (F, 4, 4), shape (h, w)."""
    with open(info_path, 'rb') as f:
        whole = pickle.load(f)
    s = whole['data_list'][i]
    A = np.asarray(s['axis_align_matrix'])
    c2w = A[None] @ np.asarray(s['cam2world'])  # the axis-aligned frame the detector knows
    K = np.asarray(s['cam2img'])[:, :3, :3]
    imgs = [osp.join(root, p) for p in s['img_paths']]
    return dict(root=root, info=s, metainfo=whole['metainfo'], imgs=imgs, K=K, c2w_aligned=c2w,
                shape=s['image_shape'])


def export_transforms_json(scene, T, folder):
    """nerfstudio's layout: OpenGL camera axes, intrinsics at the top level, relative paths."""
    os.makedirs(folder, exist_ok=True)
    K = scene['K'][0]
    h, w = scene['shape']
    frames = []
    for p, P in zip(scene['imgs'], scene['c2w_aligned']):
        gl = (T @ P) @ np.diag([1.0, -1, -1, 1])
        frames.append(dict(file_path=osp.relpath(p, folder), transform_matrix=gl.tolist()))
    path = osp.join(folder, 'transforms.json')
    with open(path, 'w') as f:
        json.dump(dict(fl_x=K[0, 0], fl_y=K[1, 1], cx=K[0, 2], cy=K[1, 2], w=w, h=h,
                       camera_model='OPENCV', frames=frames), f)
    return path


def export_posed_images(scene, T, folder):
    os.makedirs(folder, exist_ok=True)
    for i, (p, P) in enumerate(zip(scene['imgs'], scene['c2w_aligned'])):
        os.symlink(osp.abspath(p), osp.join(folder, f'{i:05d}.jpg'))
        np.savetxt(osp.join(folder, f'{i:05d}.txt'), T @ P, fmt='%.9f')
    np.savetxt(osp.join(folder, 'intrinsic.txt'), scene['K'][0], fmt='%.9f')
    return folder


def export_arkitscenes(scene, T, folder, vid='41000001'):
    """ARKitScenes' raw layout: PNG frames named by timestamp, per-frame .pincam, and the
    trajectory of world -> camera axis-angle + translation."""
    fdir = osp.join(folder, vid, f'{vid}_frames')
    for sub in ('lowres_wide', 'lowres_wide_intrinsics'):
        os.makedirs(osp.join(fdir, sub), exist_ok=True)
    h, w = scene['shape']
    lines = []
    for i, (p, P, K) in enumerate(zip(scene['imgs'], scene['c2w_aligned'], scene['K'])):
        ts = f'{100 + 0.1 * i:.3f}'
        img = cv2.imread(p)  # the decoded JPEG, stored losslessly
        cv2.imwrite(osp.join(fdir, 'lowres_wide', f'{vid}_{ts}.png'), img)
        with open(osp.join(fdir, 'lowres_wide_intrinsics', f'{vid}_{ts}.pincam'), 'w') as f:
            f.write(f'{w} {h} {K[0, 0]:.9f} {K[1, 1]:.9f} {K[0, 2]:.9f} {K[1, 2]:.9f}\n')
        w2c = np.linalg.inv(T @ P)
        r = cv2.Rodrigues(w2c[:3, :3])[0].ravel()
        lines.append(f'{ts} ' + ' '.join(f'{v:.12f}' for v in (*r, *w2c[:3, 3])))
    with open(osp.join(fdir, 'lowres_wide.traj'), 'w') as f:
        f.write('\n'.join(lines) + '\n')
    return osp.join(folder, vid)


def reference_boxes(model, scene, align=np.eye(4)):
    """The test path (the dataset, the config's test pipeline, the model's predict) on the scene,
    with its axis alignment followed by ``align`` -> corners (n, 8, 3) in the axis-aligned frame,
    labels, scores."""
    from mmengine.dataset import pseudo_collate

    from mvsdet.apis import build_test_dataset
    info = dict(scene['info'])
    info['axis_align_matrix'] = (align @ np.asarray(info['axis_align_matrix'])).tolist()
    path = osp.join(scene['root'], f'ref_{abs(hash(align.tobytes()))}.pkl')
    with open(path, 'wb') as f:
        pickle.dump(dict(metainfo=scene['metainfo'], data_list=[info]), f)
    cfg = model.cfg.copy()
    cfg.test_dataloader.dataset.update(data_root=scene['root'], ann_file=osp.basename(path))
    ds = build_test_dataset(cfg)
    with torch.no_grad():
        sample = model(**model.data_preprocessor(pseudo_collate([ds[0]]), False),
                       mode='predict')[0]
    os.unlink(path)
    p = sample.pred_instances_3d
    corners = p.bboxes_3d.corners.double().numpy()
    return (transform_points(corners, np.linalg.inv(align)), p.labels_3d.numpy(),
            p.scores_3d.numpy())


def corners_in_aligned_frame(result, T):
    """infer's corners_world (the moved world) -> the scene's axis-aligned frame."""
    c = np.array([b['corners_world'] for b in result['boxes']]).reshape(-1, 8, 3)
    return transform_points(c, np.linalg.inv(T))


def match_boxes(ref, got):
    """For each reference box, the nearest same-label box's centre distance and corner RMS
    (inf where none) -> (centre distances, corner RMS)."""
    (rc, rl, _), (gc, gl) = ref, got
    dist, rms = [], []
    for c, lab in zip(rc, rl):
        same = gc[gl == lab]
        if not len(same):
            dist.append(np.inf)
            rms.append(np.inf)
            continue
        cd = np.linalg.norm(same.mean(1) - c.mean(0), axis=1)
        j = int(cd.argmin())
        dist.append(cd[j])
        # corners in any order (a box of the same extents), nearest-corner RMS
        d = np.linalg.norm(same[j][:, None] - c[None], axis=-1)
        rms.append(float(np.sqrt((d.min(0) ** 2).mean())))
    return np.array(dist), np.array(rms)
