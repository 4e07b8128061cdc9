"""The create_data command line, run as a user runs it."""
import os.path as osp
import pickle
import subprocess
import sys

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))


def _run(*args):
    return subprocess.run([sys.executable, osp.join(ROOT, 'tools/create_data.py'), *args],
                          capture_output=True, text=True, cwd=ROOT)


def test_synthrooms_cli_oriented(tmp_path):
    r = _run('synthrooms', '--out-dir', str(tmp_path), '--split', 'val', '--num-scenes', '2',
             '--views-per-scene', '3', '--seed', '5', '--boxes', 'oriented', '--image-size',
             '60x80', '--workers', '2')
    assert r.returncode == 0, r.stderr
    with open(tmp_path / 'synthrooms_infos_val.pkl', 'rb') as f:
        info = pickle.load(f)
    assert info['metainfo']['classes'][-1] == 'sofa' and info['metainfo']['with_yaw']
    assert info['metainfo']['style'] == 'v2'  # the benchmark's style is the default
    s = info['data_list'][1]
    assert s['image_shape'] == [60, 80] and all(len(i['bbox_3d']) == 7 for i in s['instances'])
    assert not list(tmp_path.glob('posed_images/.tmp-*'))  # nothing half-written left behind
    again = _run('synthrooms', '--out-dir', str(tmp_path), '--split', 'val', '--num-scenes', '2',
                 '--views-per-scene', '3', '--seed', '5')
    assert again.returncode != 0 and '--overwrite' in again.stderr


def test_bad_image_size_is_explained():
    r = _run('synthrooms', '--out-dir', '/tmp/x', '--split', 'a', '--num-scenes', '1',
             '--views-per-scene', '1', '--seed', '1', '--image-size', '240by320')
    assert r.returncode == 2 and 'HxW' in r.stderr
