"""The tools that draw or write boxes share one default score threshold with the package.

They parse their arguments before importing the package (fast ``--help`` and argument errors),
so each carries its own literal; this reads the default from each tool's ``--help``, as a user
sees it, and compares it with ``mvsdet.visualization.SCORE_THR``.
"""
import inspect
import os.path as osp
import re
import subprocess
import sys

import pytest

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))


@pytest.mark.parametrize('tool', ['tools/demo.py', 'tools/infer.py',
                                  'tools/analysis_tools/visualize.py'])
def test_tool_score_thr_default_is_the_package_default(tool):
    from mvsdet.visualization import SCORE_THR
    r = subprocess.run([sys.executable, osp.join(ROOT, tool), '--help'],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    options = r.stdout[r.stdout.index('options:'):]
    m = re.search(r'--score-thr SCORE_THR\s.*?\(default:\s+([0-9.eE+-]+)\)', options, re.S)
    assert m, f'{tool} --help states no --score-thr default:\n{options}'
    assert float(m.group(1)) == SCORE_THR, f'{tool}: {m.group(1)} != SCORE_THR {SCORE_THR}'


def test_api_score_thr_defaults_are_the_package_default():
    from mvsdet.apis import inference_capture
    from mvsdet.visualization import SCORE_THR, compare_scene, visualize_scene
    for fn in (inference_capture, compare_scene, visualize_scene):
        assert inspect.signature(fn).parameters['score_thr'].default == SCORE_THR, fn.__name__
