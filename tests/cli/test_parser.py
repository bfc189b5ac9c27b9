"""The parser: every option documented, names/defaults/choices kept, `--version`, `--help`."""

import argparse
from importlib.metadata import version

import pytest

from peduncle import detectors
from peduncle.cli import build_parser, main


def _parsers(p: argparse.ArgumentParser, name: str = "peduncle"):
    """(name, parser) of `p` and every sub-command under it."""
    yield name, p
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub, sp in a.choices.items():
                yield from _parsers(sp, f"{name} {sub}")


def _actions(p: argparse.ArgumentParser):
    return [a for a in p._actions if not isinstance(a, argparse._SubParsersAction)]


COMMANDS = [
    "simulate",
    "sim-hardness",
    "ingest",
    "ingest-images",
    "build",
    "detect",
    "train",
    "domain-gap",
    "evaluate",
    "report",
    "models",
    "trips",
    "sql",
    "run",
    "bench",
    "study",
]


def test_every_option_has_a_help_text():
    missing = [
        f"{name} {a.option_strings or a.dest}"
        for name, p in _parsers(build_parser())
        for a in _actions(p)
        if not (a.help or "").strip()
    ]
    assert missing == []


def test_the_commands_and_their_options():
    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    assert list(sub.choices) == COMMANDS
    options = {
        name: sorted(o for a in _actions(sp) for o in a.option_strings if o.startswith("--"))
        for name, sp in _parsers(p)
    }
    storage = ["--config", "--json", "--set", "--storage"]  # every command's common options
    runs = ["--dask-address", "--dask-workers", "--help", "--models", "--seed", "--task-runner"]
    assert options == {
        "peduncle": sorted([*storage, "--help", "--version"]),
        "peduncle simulate": sorted(
            ["--help", "--cultivar", "--site", "--recordings", "--frames-per-recording"]
            + ["--seed", "--date", "--trip", "--colour", "--view", "--appearance"]
            + ["--structure", "--overwrite", *storage]
        ),
        "peduncle sim-hardness": sorted(
            ["--help", "--cultivar", "--site", "--frames", "--frames-per-recording", "--seed"]
            + ["--limit", "--out", "--view", "--appearance", "--structure", *storage]
        ),
        "peduncle ingest": sorted(
            ["--help", "--annotations", "--cultivar", "--site", "--trip", "--date", "--robot"]
            + [*storage, "--strict", "--colour-topic", "--depth-topic", "--info-topic"]
            + ["--pair-tolerance-ms", "--workers"]
        ),
        "peduncle ingest-images": sorted(
            ["--help", "--labels", "--cultivar", "--trip", "--site", "--date", *storage]
            + ["--strict", "--fruit", "--peduncle", "--type-attribute", "--margin"]
        ),
        "peduncle build": sorted(
            ["--help", "--cultivar", "--trip", *storage, "--fruit-labels", "--retrain-pepper"]
            + ["--no-features", "--split"]
        ),
        "peduncle detect": sorted(
            ["--help", "--model", "--cultivar", "--trip", *storage, "--no-export", "--ply"]
        ),
        "peduncle train": sorted(
            [
                "--help",
                "--model",
                "--cultivar",
                "--train-frames",
                "--epochs",
                "--seed",
                "--init-from",
                "--freeze",
                "--lr-scale",
                "--trip-weight",
                *storage,
            ]
        ),
        "peduncle domain-gap": sorted(["--help", "--model", "--trip", *storage]),
        "peduncle evaluate": sorted(["--help", "--trip", "--model", "--ground-truth", *storage]),
        "peduncle report": sorted(["--help", "--trip", *storage]),
        "peduncle models": sorted(["--help", "--name", *storage]),
        "peduncle trips": sorted(["--help", "--trip", "--quick", *storage]),
        "peduncle sql": sorted(["--help", "--csv", *storage]),
        "peduncle run": ["--help"],
        "peduncle run field-trip": sorted(
            runs
            + [*storage, "--inbox", "--trip", "--split", "--train", "--train-frames"]
            + ["--size-models", "--dry-run", "--cultivar", "--site", "--date"]
        ),
        "peduncle run reprocess-cultivar": sorted(runs + [*storage, "--cultivar", "--retrain"]),
        "peduncle bench": sorted(["--help", "--only", "--out", "--quick", *storage]),
        "peduncle study": sorted(
            [*storage, "--help", "--sizes", "--seeds", "--models", "--epochs", "--out", "--quick"]
            + ["--dev-frames", "--test-frames", "--trip-frames-per-recording", "--cultivar"]
            + ["--train-frames-per-recording"]
        ),
    }


def test_defaults_and_choices():
    p = build_parser()
    a = p.parse_args(["simulate", "out"])
    assert (a.cultivar, a.site, a.recordings, a.frames_per_recording, a.seed) == (
        "all",
        "all",
        2,
        5,
        0,
    )
    assert (a.date, a.trip, a.colour, a.config, a.set) == ("2026-03-02", None, "raw", None, [])
    assert (a.view, a.appearance, a.structure) == ("closeup", "auto", "none")
    a = p.parse_args(["simulate", "out", "--structure", "fork,calyx"])
    assert a.structure == "fork,calyx"  # checked by sim.structure.parse_structure (exit 2)
    a = p.parse_args(["sim-hardness"])
    assert (a.frames, a.frames_per_recording, a.seed, a.limit, a.out) == (50, 5, 12345, 0.35, None)
    assert (a.view, a.appearance, a.structure) == ("closeup", "auto", "none")
    assert p.parse_args(["sim-hardness", "--structure", "all"]).structure == "all"
    a = p.parse_args(["ingest", "x.mcap"])
    assert (a.paths, a.workers, a.strict, a.pair_tolerance_ms) == (["x.mcap"], 0, False, None)
    a = p.parse_args(["ingest-images", "d", "--labels", "l.csv", "--cultivar", "c", "--trip", "t"])
    assert (a.fruit, a.peduncle, a.type_attribute, a.margin) == ("fruit", "peduncle", "Type", None)
    a = p.parse_args(["train", "--model", "pfh-svm"])
    assert (a.cultivar, a.train_frames, a.epochs, a.seed, a.storage) == ("all", None, None, 0, None)
    a = p.parse_args(["run", "field-trip"])
    assert (a.paths, a.models, a.train_frames, a.seed) == ([], None, None, 0)
    assert (a.task_runner, a.dask_address, a.dask_workers) == ("local", None, 2)
    a = p.parse_args(["bench"])
    assert (a.quick, a.only, a.out) == (False, [], None)
    kinds = list(detectors.kinds())
    choices = {
        name: {o: list(x.choices) for x in _actions(sp) if x.choices for o in x.option_strings}
        for name, sp in _parsers(p)
    }
    assert choices["peduncle train"] == {"--model": kinds}
    assert choices["peduncle simulate"] == {
        "--colour": ["raw", "jpeg"],
        "--view": ["closeup", "wide"],
    }
    assert choices["peduncle sim-hardness"] == {"--view": ["closeup", "wide"]}
    from peduncle.sim.appearance import VIEWS  # the parser spells them out, to stay light

    assert list(VIEWS) == ["closeup", "wide"]
    assert choices["peduncle build"] == {"--split": ["train", "validation", "test"]}
    for flow in ("field-trip", "reprocess-cultivar"):
        assert choices[f"peduncle run {flow}"] == {
            "--models": kinds,
            "--task-runner": ["local", "dask"],
            **(
                {"--size-models": kinds, "--split": ["train", "validation", "test"]}
                if flow == "field-trip"
                else {}
            ),
        }


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code in (0, None)
    assert capsys.readouterr().out == f"peduncle {version('peduncle')}\n"


@pytest.mark.parametrize("command", [[], *([c] for c in COMMANDS), ["run", "field-trip"]])
def test_help(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([*command, "--help"])
    assert exc.value.code in (0, None)
    out = capsys.readouterr().out
    assert out.startswith(f"usage: {' '.join(['peduncle', *command])}")


def test_usage_errors_exit_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main([])
    assert exc.value.code == 2
    assert "the following arguments are required: COMMAND" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["train", "--model", "nope"])
    assert exc.value.code == 2
    assert "invalid choice: 'nope'" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv",
    [
        # before: the last folder won, the first trip's frames were stored unlabelled (rc 0)
        ["ingest", "a", "b", "--annotations", "a/ann", "--annotations", "b/ann"],
        ["train", "--model", "pfh-svm", "--seed", "1", "--seed", "2"],
        ["ingest", "a", "--storage", "s", "--storage", "t"],
    ],
)
def test_a_single_value_option_given_twice_is_a_usage_error(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert f"{argv[-2]} given twice: it takes one value" in capsys.readouterr().err


def test_every_single_value_option_is_checked_once():
    stack, parsers = [build_parser()], 0
    while stack:
        parser, parsers = stack.pop(), parsers + 1
        for action in parser._actions:
            assert type(action) is not argparse._StoreAction, action.option_strings
            if isinstance(action, argparse._SubParsersAction):
                stack += list(action.choices.values())
    assert parsers > 10  # every command's parser was walked


@pytest.mark.parametrize(
    "argv",
    [
        ["--set", "a.b=1", "--storage", "s", "--json", "ingest", "x.mcap", "--set", "c.d=2"],
        ["ingest", "x.mcap", "--set", "a.b=1", "--storage", "s", "--json", "--set", "c.d=2"],
    ],
)
def test_common_options_before_or_after_the_command(argv):
    from peduncle.cli.parser import merge_common

    a = merge_common(build_parser().parse_args(argv))
    assert (a.storage, a.json, a.config) == ("s", True, None)
    assert sorted(a.set) == ["a.b=1", "c.d=2"]
    assert not any(k.startswith("top_") for k in vars(a))


def test_both_sets_apply_in_order_and_two_storages_or_configs_are_refused(capsys):
    from peduncle.cli.parser import merge_common

    argv = ["--storage", "s", "--set", "x.y=1", "build", "--storage", "s", "--set", "x.y=2"]
    a = merge_common(build_parser().parse_args(argv))
    assert (a.storage, a.set) == ("s", ["x.y=1", "x.y=2"])
    # sweep 9: `--config a.toml CMD --config b.toml` (or two storages) dropped the first, exit 0
    for option in ("--storage", "--config"):
        with pytest.raises(SystemExit) as stop:
            main([option, "a", "build", option, "b"])
        assert stop.value.code == 2
        assert f"{option} given before and after the command (a, b)" in capsys.readouterr().err


def test_help_shows_defaults_and_exit_codes(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "seed of the frame selection and of training (default: 0)" in text
    assert "exit status: 0 done;" in text and "3 nothing to do" in text


def test_a_bad_config_value_after_the_command_exits_2_naming_the_field(tmp_path, capsys):
    assert main(["simulate", str(tmp_path / "t"), "--set", "camera.fx=abc"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "camera.fx" in err


def test_set_after_the_command_reaches_the_config():
    from peduncle.cli import options
    from peduncle.cli.parser import merge_common

    argv = ["ingest", "x.mcap", "--set", "ingest.pair_tolerance_ms=30"]
    cfg = options.config(merge_common(build_parser().parse_args(argv)))
    assert cfg.ingest.pair_tolerance_ms == 30.0 and cfg.ingest.pair_tolerance_ns == 30_000_000


@pytest.mark.parametrize(
    "command",
    [
        ["ingest", "x.mcap"],
        ["ingest-images", "d", "--labels", "l.csv", "--cultivar", "c", "--trip", "t"],
    ],
)
def test_a_date_that_is_no_date_is_refused_before_anything_runs(command, capsys):
    """Before: 'not a date', 'yesterday' were stored as the frames' date."""
    with pytest.raises(SystemExit) as exit_:
        build_parser().parse_args([*command, "--date", "yesterday"])
    assert exit_.value.code == 2 and "YYYY-MM-DD" in capsys.readouterr().err
    args = build_parser().parse_args([*command, "--date", "2026-05-02"])
    assert args.date == "2026-05-02"


@pytest.mark.parametrize("value", ["-1", "99999999999999999999", "x"])
def test_a_seed_numpy_cannot_take_is_a_usage_error_naming_the_option(value, capsys):
    """Sweep 6, L10: `train --seed -1` failed after loading the data, with numpy's message."""
    from peduncle.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["train", "--model", "pfh-svm", "--seed", value])
    assert exit_.value.code == 2
    assert "argument --seed: " in capsys.readouterr().err
