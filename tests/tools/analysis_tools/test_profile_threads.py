"""tools/analysis_tools/profile_threads.py: its arguments, and the JSON line it reads from each
profiler run (the runs themselves are tools/analysis_tools/profile_train_iter.py's, tested
there)."""
import pytest

from .. import load_tool


def test_reads_the_last_json_line_and_names_a_run_without_one():
    tool = load_tool('analysis_tools/profile_threads.py')
    out = 'log line\n{"total_s": 1.0}\n[profile] text\n{"total_s": 2.5, "threads": 1}\n'
    assert tool._last_json(out, 'x') == {'total_s': 2.5, 'threads': 1}
    with pytest.raises(SystemExit, match='copy 3 printed no JSON line'):
        tool._last_json('no json here\n', 'copy 3')


def test_needs_two_threads_or_more():
    tool = load_tool('analysis_tools/profile_threads.py')
    with pytest.raises(SystemExit, match='--threads must be >= 2'):
        tool.main(['--threads', '1'])
