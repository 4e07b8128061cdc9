"""The shared entry point of tools/train.py and tools/test.py."""
import os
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
