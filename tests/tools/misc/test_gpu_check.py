"""tools/misc/gpu_check.sh runs on a machine without CUDA: every step either completes at small sizes or
is skipped with its reason, and the JSON it leaves holds computed figures."""
import json
import os
import subprocess
import sys
import os.path as osp

from .. import ROOT


def test_gpu_check_runs_on_cpu(tmp_path):
    env = dict(os.environ, PYTHON=sys.executable, WHEELS=str(tmp_path / 'no_wheels'))
    env.pop('OUT', None)
    p = subprocess.run(['bash', osp.join(ROOT, 'tools/misc/gpu_check.sh'), str(tmp_path)], cwd=ROOT,
                       env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    out = json.loads((tmp_path / 'gpu_check.json').read_text())
    steps = out['steps']
    assert out['device'] == 'cpu' and out['quick'] is True
    assert all(s['status'] in ('ok', 'skipped') for s in steps.values()), steps
    assert steps['env']['cuda_available'] is False
    lift = steps['lifting']['summary']
    assert lift['pssw_100views_extra_gb'] >= 0 and lift['pssw_over_naive_time'] > 0
    assert (tmp_path / 'lifting_cpu.json').exists()
    tr = steps['train_step']
    assert tr['torch']['seconds'] > 0 and tr['torch']['losses']['loss_render'] > 0
    assert tr['gsplat'] == dict(status='skipped', reason='gsplat needs CUDA')
    # the channels-last 3D layout is the same training step, up to float32 rounding
    cl = tr['channels_last_3d']
    assert cl['seconds'] > 0 and max(cl['loss_rel'].values()) < 1e-4
    assert min(g['cosine'] for g in cl['grads'].values()) > 0.999
    assert steps['rasterizer']['status'] == 'skipped'
    amp = steps['amp']
    assert amp['status'] == 'ok' and amp['bfloat16']['loss_rel']['loss_render'] < 0.1
    # the model's own conv-stack autocast runs too: its losses stay near float32's; on these
    # random weights only the head's gradient keeps its direction well (measured 0.994; the
    # backbone's 0.34, against 0.10 with the whole forward under autocast)
    own = amp['model_autocast_bfloat16']
    assert max(own['loss_rel'].values()) < 0.1
    assert own['grads']['bbox_head']['cosine'] > 0.9
