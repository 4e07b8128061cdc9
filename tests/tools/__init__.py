import os.path as osp

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))


def load_tool(path: str):
    """The script ``tools/<path>`` as a module (scripts are not a package: no sys.path edits)."""
    from mvsdet.engine.cli import load_script
    return load_script(osp.join(ROOT, 'tools', path),
                       'tool_' + osp.splitext(path)[0].replace('/', '_'))
