import pytest

from mvsdet.engine.cli import load_script, run_main


def test_load_script_runs_the_file_as_a_fresh_module(tmp_path):
    script = tmp_path / 'some_tool.py'
    script.write_text('calls = []\n\n\ndef add(x):\n    calls.append(x)\n    return sum(calls)\n')
    first = load_script(str(script))
    assert first.__name__ == 'mvsdet_tool_some_tool'
    assert first.add(2) == 2 and first.add(3) == 5
    # a second load executes the file again: no state carried over from the first module
    second = load_script(str(script), name='other')
    assert second.__name__ == 'other' and second.calls == [] and first.calls == [2, 3]


def test_load_script_names_a_missing_file(tmp_path):
    missing = tmp_path / 'absent.py'
    with pytest.raises(FileNotFoundError, match='absent.py: no such script'):
        load_script(str(missing))


@pytest.mark.parametrize('error,shown', [
    (FileNotFoundError('cfg.py: not found'), 'cfg.py: not found'),
    (KeyError("'ann_file' missing"), "'ann_file' missing"),
    (ValueError('bad value'), 'bad value')])
def test_run_main_turns_bad_input_into_one_line_and_exit_2(capsys, monkeypatch, error, shown):
    monkeypatch.delenv('MVSDET_TRACEBACK', raising=False)

    def main():
        raise error

    with pytest.raises(SystemExit) as exit_info:
        run_main(main, 'tool')
    assert exit_info.value.code == 2
    assert capsys.readouterr().err == f'tool: error: {shown}\n'


def test_run_main_reraises_with_traceback_switch_and_leaves_other_errors(monkeypatch):
    monkeypatch.setenv('MVSDET_TRACEBACK', '1')
    with pytest.raises(ValueError):
        run_main(lambda: (_ for _ in ()).throw(ValueError('x')), 'tool')
    monkeypatch.delenv('MVSDET_TRACEBACK')
    with pytest.raises(RuntimeError):  # not bad input: a real bug keeps its traceback
        run_main(lambda: (_ for _ in ()).throw(RuntimeError('bug')), 'tool')
