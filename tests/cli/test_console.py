"""The command line's output: results on stdout (stderr under --json), tables never folded to a
pipe's 80 columns when a width is asked for."""

import json

from rich.table import Table

from peduncle.cli import console


def _wide_table() -> Table:
    table = Table()
    for i in range(6):
        table.add_column(f"column number {i}")
    table.add_row(*(f"value-{i}-" + "x" * 12 for i in range(6)))
    return table


def test_a_table_keeps_its_width_in_a_pipe(capsys):
    console.print_table(_wide_table(), min_width=160)
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 5 and max(map(len, lines)) > 80  # one line per row, not wrapped


def test_json_mode_moves_results_to_stderr_and_emits_json_on_stdout(capsys):
    args = type("Args", (), {"json": True})
    console.json_mode(True)
    try:
        console.out.print("a result")
        console.emit(args, {"b": 1, "a": [1, 2]})
    finally:
        console.json_mode(False)
    captured = capsys.readouterr()
    assert json.loads(captured.out) == {"b": 1, "a": [1, 2]}
    assert list(json.loads(captured.out)) == ["b", "a"]  # the summary's own order
    assert "a result" in captured.err
    console.out.print("back on stdout")
    assert "back on stdout" in capsys.readouterr().out


def test_names_from_data_print_as_they_are_without_markup_or_control_characters(capsys):
    name = "[/] [red]x \x1b[2J"
    console.out.print("recording " + console.plain(name))
    out = capsys.readouterr().out
    assert "[/] [red]x ?[2J" in out and "\x1b" not in out
    console.print_error(ValueError("peduncle[sql] needs [/bold]"))
    assert "peduncle[sql] needs [/bold]" in capsys.readouterr().err


def test_a_failing_command_under_json_still_prints_one_json_document(tmp_path, capsys):
    from peduncle.cli import main

    rc = main(["--storage", str(tmp_path), "--json", "report", "--trip", "nosuch"])
    doc = json.loads(capsys.readouterr().out)  # before: stdout was empty
    assert rc == doc["exit_code"] != 0 and doc["errors"]


def test_ctrl_c_is_one_line_and_exit_130(tmp_path, capsys, monkeypatch):
    from peduncle.cli import main, results

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(results, "cmd_evaluate", interrupted)
    rc = main(["--storage", str(tmp_path), "evaluate"])
    err = capsys.readouterr().err
    assert rc == 130 and "interrupted" in err and "Traceback" not in err


def test_sigterm_unwinds_as_ctrl_c_does_and_exits_143(tmp_path, capsys, monkeypatch):
    # once: SIGTERM's default action ended the process with no clean-up (exit -15); the real
    # signal is sent in tests/test_train.py (a training's checkpoint folder is removed)
    import signal

    from peduncle.cli import Terminated, main, results

    seen = {}

    def terminated(args):
        seen["handler"] = signal.getsignal(signal.SIGTERM)
        raise Terminated

    monkeypatch.setattr(results, "cmd_evaluate", terminated)
    before = signal.getsignal(signal.SIGTERM)
    rc = main(["--storage", str(tmp_path), "--json", "evaluate"])
    captured = capsys.readouterr()
    assert rc == 143 and "terminated" in captured.err and "Traceback" not in captured.err
    assert json.loads(captured.out)["exit_code"] == 143
    assert seen["handler"] is not signal.SIG_DFL  # while the command ran
    assert signal.getsignal(signal.SIGTERM) is before  # and given back after it
