"""Where a measurement came from: the code revision that results files and releases record."""
import hashlib
import os.path as osp
import subprocess
from typing import Optional

# the repository this package is checked out in (an editable install); a wheel install has none
REPO_ROOT = osp.dirname(osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__)))))
TRACKED_CODE = ('projects', 'configs', 'tools', 'setup.py')


def git_revision(root: str = REPO_ROOT) -> Optional[str]:
    """HEAD of the git checkout at ``root``, with ``+dirty`` when tracked code (``TRACKED_CODE``)
    differs from it: a figure then says it came from uncommitted code. None outside a checkout
    (or without git)."""
    def git(*args):
        return subprocess.run(['git', *args], cwd=root, capture_output=True, text=True,
                              check=True).stdout.strip()
    try:
        rev = git('rev-parse', 'HEAD')
        dirty = git('status', '--porcelain', '--untracked-files=no', '--', *TRACKED_CODE)
    except Exception:  # noqa: BLE001  (no git, not a checkout)
        return None
    return rev + '+dirty' if dirty else rev


def file_sha256(path: str) -> str:
    """The sha256 of a file's bytes (hex), read in 1 MiB blocks: which checkpoint a figure came
    from."""
    h = hashlib.sha256()
    with open(path, 'rb') as f:
        for block in iter(lambda: f.read(1 << 20), b''):
            h.update(block)
    return h.hexdigest()
