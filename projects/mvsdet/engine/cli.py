"""The shared entry point of tools/train.py and tools/test.py, and the loader by which one script
under tools/ uses another."""
import importlib.util
import os
import os.path as osp
import sys


def run_main(main, tool: str) -> None:
    """Run ``main()``; bad input (config, checkpoint, data: FileNotFoundError, KeyError,
    ValueError) ends with one line ``<tool>: error: ...`` and exit code 2 instead of a traceback
    through mmengine. ``MVSDET_TRACEBACK=1`` re-raises to show where it came from."""
    try:
        main()
    except (FileNotFoundError, KeyError, ValueError) as e:
        if os.environ.get('MVSDET_TRACEBACK') == '1':
            raise
        msg = str(e.args[0] if isinstance(e, KeyError) and e.args else e)
        if 'Original Traceback' in msg:  # raised in a DataLoader worker: its own last line
            msg = msg.strip().splitlines()[-1]
        print(f'{tool}: error: {msg}', file=sys.stderr)
        sys.exit(2)


def load_script(path: str, name: str = None):
    """The Python file ``path`` as a module. The scripts under tools/ are not a package, so one that
    reuses another (its scoring, its tables) loads it by path rather than editing ``sys.path``.
    ``name`` defaults to ``mvsdet_tool_<file stem>``; a second load makes a fresh module."""
    if not osp.isfile(path):
        raise FileNotFoundError(f'{path}: no such script')
    name = name or 'mvsdet_tool_' + osp.splitext(osp.basename(path))[0]
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
