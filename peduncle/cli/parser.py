"""The `peduncle` argument parser: every sub-command, its options and their help."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .. import detectors, package_version
from . import catalog, data, models, options, results, run, sim, study
from .console import EXIT_CODES_HELP

DESCRIPTION = "The `peduncle` command line."
# what add_subparsers returns (argparse's own, private, class)
Subcommands = argparse._SubParsersAction
STORAGE_HELP = "storage root: path or URL (default $PEDUNCLE_STORAGE, else storage/)"


class VersionAction(argparse.Action):
    """``--version``: print ``peduncle <version>`` on stdout and exit 0; the version is looked
    up only when asked for."""

    def __init__(self, option_strings: list[str], dest: str = argparse.SUPPRESS, **kwargs) -> None:
        super().__init__(option_strings, dest=dest, default=argparse.SUPPRESS, nargs=0, **kwargs)

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: object,
        option_string: str | None = None,
    ) -> None:
        print(f"peduncle {package_version()}", file=sys.stdout)
        parser.exit()


def _add_view_options(p: argparse.ArgumentParser, wide: str) -> None:
    """--view, --appearance and --structure (simulate, sim-hardness); `wide` ends --view's help
    on wide views (the choices are sim.appearance.VIEWS, not imported here to keep the parser
    light; --structure is checked by sim.structure.parse_structure, a bad value exits 2)."""
    p.add_argument(
        "--view",
        choices=("closeup", "wide"),
        default="closeup",
        help="closeup: the eye-in-hand camera before picking (640x480, one target fruit); "
        f"wide: a stretch of the row 0.4-1.0 m away (1280x720, many fruit, {wide})",
    )
    p.add_argument(
        "--appearance",
        default="auto",
        metavar="EFFECTS",
        help="real-camera effects: auto (real for wide views, none for close-ups), none, real, "
        "all, or a comma list of leaf-texture, backlight, blur, noise, cast, jpeg",
    )
    p.add_argument(
        "--structure",
        default="none",
        metavar="PARTS",
        help="plant structure beyond the default plant (opt-in): none (default), fork (1-2 "
        "shoots of the peduncle's thickness at the fruit's node), calyx (a 3D calyx cup and "
        "sepals), fork,calyx or all",
    )


def _add_sim(sub: Subcommands) -> None:
    """simulate, sim-hardness (`sim`)."""
    s = sub.add_parser(
        "simulate",
        help="write a synthetic field trip (MCAP recordings + annotations + ground truth)",
    )
    s.add_argument(
        "out", type=Path, help="the trip's folder (recordings/, annotations/, ground_truth/)"
    )
    s.add_argument("--cultivar", default="all", help="ducati, mercuno, a comma list, or all")
    s.add_argument(
        "--site", default="all", help="cleveland, giru, a comma list, or all (taken in turn)"
    )
    s.add_argument("--recordings", type=int, default=2, help="recordings per cultivar")
    s.add_argument("--frames-per-recording", type=int, default=5, help="frames in each recording")
    s.add_argument("--seed", type=options.seed, default=0, help="random seed of the scenes")
    s.add_argument("--date", default="2026-03-02", help="trip date (YYYY-MM-DD)")
    s.add_argument("--trip", type=options.slug("trip"), help="trip name (default: the date)")
    s.add_argument(
        "--colour",
        choices=("raw", "jpeg"),
        default="raw",
        help="colour messages: raw (sensor_msgs/Image, rgb8) or jpeg (CompressedImage)",
    )
    _add_view_options(s, "all peduncles labelled")
    s.add_argument(
        "--overwrite",
        action="store_true",
        help="empty OUT's recordings/, annotations/ and ground_truth/ first when they hold "
        "another trip (by default such a folder is refused)",
    )
    s.set_defaults(func=sim.cmd_simulate)

    h = sub.add_parser(
        "sim-hardness",
        help="F1 of single-cue rules, fixed and fitted (on another seed), on simulated frames "
        "(must stay low)",
    )
    h.add_argument("--cultivar", default="all", help="ducati, mercuno, a comma list, or all")
    h.add_argument(
        "--site", default="all", help="cleveland, giru, a comma list, or all (taken in turn)"
    )
    h.add_argument("--frames", type=int, default=50, help="frames per cultivar")
    h.add_argument(
        "--frames-per-recording",
        type=int,
        default=5,
        help="frames per simulated recording (--frames is rounded up to whole recordings)",
    )
    h.add_argument("--seed", type=options.seed, default=12345, help="random seed of the scenes")
    h.add_argument(
        "--limit",
        type=float,
        default=0.35,
        help="the F1 no single-cue rule may exceed (exit status 1 above it)",
    )
    h.add_argument("--out", metavar="PATH", help="also write the figures to this JSON file")
    _add_view_options(h, "the RoIs of every visible fruit")
    h.set_defaults(func=sim.cmd_sim_hardness)


def _add_data(sub: Subcommands) -> None:
    """ingest, ingest-images, build (`data`)."""
    i = sub.add_parser("ingest", help="field recordings (MCAP) into the frames dataset")
    i.add_argument("paths", nargs="+", metavar="PATH", help=".mcap files or directories of them")
    i.add_argument("--annotations", help="annotation masks: DIR/<recording stem>/<stamp_ns>.png")
    i.add_argument(
        "--cultivar",
        type=options.slug("cultivar"),
        help="override the recordings' field_trip metadata",
    )
    i.add_argument("--site", type=options.slug("site"), help="override the recordings' site")
    i.add_argument("--trip", type=options.slug("trip"), help="override the recordings' trip name")
    i.add_argument(
        "--date",
        type=options.date,
        help="override the recordings' date, YYYY-MM-DD (it names the trip when neither --trip "
        "nor the metadata does)",
    )
    i.add_argument("--robot", help="override the recordings' robot name")
    i.add_argument(
        "--strict",
        action="store_true",
        help="any problem fails the recording, which then writes nothing",
    )
    i.add_argument("--colour-topic", help="colour topic (default: robot names, else by schema)")
    i.add_argument("--depth-topic", help="depth topic (default: robot names, else by schema)")
    i.add_argument("--info-topic", help="camera calibration topic")
    i.add_argument(
        "--pair-tolerance-ms",
        type=float,
        help="colour/depth stamp pairing tolerance in ms (default: ingest.pair_tolerance_ms, 20)",
    )
    i.add_argument(
        "--workers",
        type=options.count(0, "0: one per core"),
        default=0,
        help="encoder threads; 0: one per core (default: cores)",
    )
    i.set_defaults(func=data.cmd_ingest)

    g = sub.add_parser(
        "ingest-images", help="colour images with VIA/COCO polygon labels into the frames dataset"
    )
    g.add_argument("dir", type=Path, metavar="DIR", help="folder of the colour images")
    g.add_argument(
        "--labels", required=True, type=Path, help="VIA CSV, VIA JSON or COCO JSON polygons"
    )
    g.add_argument(
        "--cultivar", type=options.slug("cultivar"), required=True, help="the images' cultivar"
    )
    g.add_argument("--trip", type=options.slug("trip"), required=True, help="the images' trip name")
    g.add_argument("--site", type=options.slug("site"), help="the images' site")
    g.add_argument("--date", type=options.date, help="the images' date (YYYY-MM-DD)")
    g.add_argument(
        "--strict",
        action="store_true",
        help="any problem (an unreadable image, a bad region) fails the import: nothing written",
    )
    g.add_argument(
        "--fruit",
        default="fruit",
        help="region types (VIA attribute / COCO category) meaning fruit, comma list",
    )
    g.add_argument("--peduncle", default="peduncle", help="region types meaning peduncle")
    g.add_argument("--type-attribute", default="Type", help="VIA region attribute with the type")
    g.add_argument(
        "--margin",
        type=int,
        help="unlabelled ring around peduncles, px (default annotation.peduncle_margin_px)",
    )
    g.set_defaults(func=data.cmd_ingest_images)

    b = sub.add_parser(
        "build", help="frames -> pepper detection, RoIs and labelled points (incremental)"
    )
    b.add_argument(
        "--cultivar",
        type=options.slug("cultivar"),
        help="only this cultivar's recordings (default: all)",
    )
    b.add_argument(
        "--trip", type=options.slug("trip"), help="only this trip's recordings (default: all)"
    )
    b.add_argument(
        "--fruit-labels",
        help="simulator ground_truth/ directory: fruit pixels to train the pepper model",
    )
    b.add_argument(
        "--retrain-pepper", action="store_true", help="train a new pepper model even if one exists"
    )
    b.add_argument("--no-features", action="store_true", help="skip the normals/FPFH cache")
    b.add_argument(
        "--split",
        choices=("train", "validation", "test"),
        help="put new recordings in this split (a held-out trip)",
    )
    b.set_defaults(func=data.cmd_build)


def _add_models(sub: Subcommands) -> None:
    """detect, train (`models`)."""
    d = sub.add_parser(
        "detect", help="score RoIs with a trained model, filter, cutting pose (incremental)"
    )
    d.add_argument(
        "--model", required=True, help="NAME or NAME@VERSION, e.g. miniinception-all-41f"
    )
    d.add_argument(
        "--cultivar", type=options.slug("cultivar"), help="only this cultivar's RoIs (default: all)"
    )
    d.add_argument(
        "--trip",
        type=options.slug("trip"),
        help="only this trip's RoIs, and export only it (default: every trip)",
    )
    d.add_argument("--no-export", action="store_true", help="skip the Foxglove MCAP per trip")
    d.add_argument(
        "--ply", action="store_true", help="also write a PLY of each RoI's final cluster"
    )
    d.set_defaults(func=models.cmd_detect)

    t = sub.add_parser("train", help="train a detector on rois/points")
    t.add_argument("--model", required=True, choices=detectors.kinds(), help="the detector kind")
    t.add_argument(
        "--cultivar",
        type=options.slug("cultivar", also=("all",)),
        default="all",
        help="a cultivar in storage, or all (one model for every one)",
    )
    t.add_argument(
        "--train-frames",
        type=int,
        help="train on N annotated training frames, seeded (41 / 74: the paper's two CNNs)",
    )
    t.add_argument("--epochs", type=int, help="MiniInception epochs (default miniinception.epochs)")
    t.add_argument(
        "--seed", type=options.seed, default=0, help="seed of the frame selection and of training"
    )
    t.add_argument(
        "--init-from",
        metavar="NAME[@VERSION]",
        help="fine-tune: start from this MiniInception artefact's weights (default: random)",
    )
    t.add_argument(
        "--freeze",
        type=int,
        default=0,
        metavar="N",
        help="fine-tune: keep the first N of MiniInception's 8 conv stages (conv1 .. conv8) "
        "as the parent's, batch-norm statistics included (default 0)",
    )
    t.add_argument(
        "--lr-scale",
        type=float,
        metavar="X",
        help="fine-tune: learning rate = miniinception.lr x X (default 0.1)",
    )
    t.add_argument(
        "--trip-weight",
        type=models.trip_weight,
        action="append",
        metavar="TRIP=W",
        help="MiniInception: the training RoIs of TRIP count W times in the loss (default 1; "
        "repeatable)",
    )
    t.set_defaults(func=models.cmd_train)

    g = sub.add_parser(
        "domain-gap",
        help="a colour model on another domain's labelled frames (e.g. real images after "
        "simulation): pixel F1, AP, colour distance (read-only)",
    )
    g.add_argument(
        "--model", required=True, help="NAME or NAME@VERSION (miniinception, colour-only)"
    )
    g.add_argument(
        "--trip",
        required=True,
        type=options.slug("trip"),
        help="an ingested and built trip of labelled colour frames (ingest-images, build)",
    )
    g.set_defaults(func=models.cmd_domain_gap)


def _add_results(sub: Subcommands) -> None:
    """evaluate, report (`results`)."""
    ev = sub.add_parser(
        "evaluate", help="PR curves, F1, AP, pose errors and cut success -> metrics dataset"
    )
    ev.add_argument(
        "--trip",
        type=options.slug("trip"),
        help="only this trip (default: every trip with detections)",
    )
    ev.add_argument("--model", help="a model name (default: every model detected with)")
    ev.add_argument("--ground-truth", help="a simulated trip's ground_truth/ folder to read first")
    ev.set_defaults(func=results.cmd_evaluate)

    rp = sub.add_parser("report", help="HTML reports, summary.json and CSV for one trip")
    rp.add_argument(
        "--trip",
        type=options.slug("trip"),
        required=True,
        help="the trip to report on (run evaluate for it first)",
    )
    rp.set_defaults(func=results.cmd_report)


def _add_run(sub: Subcommands) -> None:
    """run field-trip / reprocess-cultivar, bench (`run`)."""
    r = sub.add_parser("run", help="run a Prefect flow: field-trip or reprocess-cultivar")
    flows = r.add_subparsers(dest="flow", required=True)
    ft = flows.add_parser(
        "field-trip",
        help="new recordings -> ingest -> build -> train (if needed) -> detect -> evaluate -> report",
    )
    ft.add_argument(
        "--inbox",
        help="a field trip folder (recordings/, annotations/, ground_truth/), or a folder of "
        "them (<inbox>/<trip>/...: each folder names its trip)",
    )
    ft.add_argument(
        "--dry-run",
        action="store_true",
        help="print what the run would do (trips, recordings, models to train) and stop",
    )
    ft.add_argument("paths", nargs="*", help="recordings (files or folders), besides the inbox")
    ft.add_argument(
        "--trip",
        type=options.slug("trip"),
        help="trip name (default: from each recording's metadata)",
    )
    ft.add_argument(
        "--cultivar",
        type=options.slug("cultivar"),
        help="the cultivar of recordings whose metadata names none (ROS 1 bags); "
        "the others keep their own",
    )
    ft.add_argument(
        "--site",
        type=options.slug("site"),
        help="the site of recordings whose metadata names none; the others keep their own",
    )
    ft.add_argument(
        "--date",
        type=options.date,
        help="the date (YYYY-MM-DD) of recordings whose metadata names none; the others keep "
        "their own",
    )
    ft.add_argument(
        "--split",
        choices=("train", "validation", "test"),
        help="put the new recordings in this split (test: a held-out trip)",
    )
    ft.add_argument("--train", action="store_true", help="retrain even if models exist")
    ft.add_argument(
        "--train-frames",
        type=int,
        nargs="*",
        help="also train size variants on N frames (e.g. 41 74)",
    )
    ft.add_argument(
        "--size-models",
        nargs="+",
        choices=detectors.kinds(),
        help="the kinds trained at each --train-frames size (default: every --models kind)",
    )
    rc = flows.add_parser(
        "reprocess-cultivar", help="one cultivar from its frames onward (optionally retrain)"
    )
    rc.add_argument(
        "--cultivar", type=options.slug("cultivar"), required=True, help="a cultivar in storage"
    )
    rc.add_argument("--retrain", action="store_true", help="retrain the cultivar's own models")
    for f in (ft, rc):
        f.add_argument(
            "--models",
            nargs="*",
            choices=detectors.kinds(),
            help=f"detector kinds (default: {' '.join(detectors.default_kinds())})",
        )
        f.add_argument("--seed", type=options.seed, default=0, help="training seed")
        f.add_argument(
            "--task-runner",
            choices=("local", "dask"),
            default="local",
            help="where the tasks run: this process's threads, or a Dask cluster",
        )
        f.add_argument("--dask-address", help="a Dask scheduler (tcp://host:8786)")
        f.add_argument(
            "--dask-workers",
            type=options.count(1),
            default=2,
            help="local cluster size without an address",
        )
    r.set_defaults(func=run.cmd_run)

    bn = sub.add_parser("bench", help="run the benchmarks, write bench-results/latest.json")
    bn.add_argument("--quick", action="store_true", help="small sizes (what CI runs)")
    bn.add_argument(
        "--only",
        action="append",
        default=[],
        metavar="NAME",
        help="run only this benchmark suite (repeatable; default: every suite)",
    )
    bn.add_argument("--out", help="results JSON (default bench-results/latest.json)")
    bn.set_defaults(func=run.cmd_bench)


def _add_study(sub: Subcommands) -> None:
    """study (`study`)."""
    d = study.DEFAULTS
    s = sub.add_parser(
        "study",
        help="the comparative study: learning curves over sizes and seeds, choices on a "
        "development trip, a test trip touched once -> study report",
    )
    s.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        metavar="N",
        help=f"training-set sizes in frames (default {' '.join(map(str, d.sizes))})",
    )
    s.add_argument(
        "--seeds",
        type=options.seed,
        nargs="+",
        metavar="S",
        help=f"training seeds (default {' '.join(map(str, d.seeds))})",
    )
    s.add_argument(
        "--models",
        nargs="+",
        choices=detectors.kinds(),
        help=f"detector kinds (default: {' '.join(d.kinds)})",
    )
    s.add_argument("--epochs", type=int, help="MiniInception epochs (default miniinception.epochs)")
    s.add_argument("--out", help="report folder (default <storage>/reports/study/)")
    s.add_argument(
        "--dev-frames",
        type=int,
        help=f"frames of the development trip, all cultivars (default {d.dev_frames})",
    )
    s.add_argument(
        "--test-frames",
        type=int,
        help=f"frames of the test trip, all cultivars (default {d.test_frames})",
    )
    s.add_argument(
        "--trip-frames-per-recording",
        type=int,
        help=f"frames per recording of the development and test trips "
        f"(default {d.trip_frames_per_recording})",
    )
    s.add_argument(
        "--train-frames-per-recording",
        type=int,
        help=f"frames per recording of the training trip (default {d.train_frames_per_recording})",
    )
    s.add_argument("--cultivar", help="ducati, mercuno, a comma list, or all (default all)")
    s.add_argument(
        "--quick",
        action="store_true",
        help="a tiny run: sizes 4 8, seed 0, 2 epochs, 8-frame trips (the other options still apply)",
    )
    s.set_defaults(func=study.cmd_study)


class HelpFormatter(argparse.HelpFormatter):
    """Every option's help ends with its default, unless it has none (None, False, []) or the
    help already says it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            action.option_strings
            and not (default is None or default is False or default == [])
            and default is not argparse.SUPPRESS
            and "default" not in text
        ):
            shown = " ".join(map(str, default)) if isinstance(default, list | tuple) else default
            text += f" (default: {shown})"
        return text


def _add_common(p: argparse.ArgumentParser, prefix: str = "") -> None:
    """--config, --set, --storage, --json: on the top-level parser (dests ``top_*``) and on every
    command, so they may stand before or after the command (`merge_common` joins them)."""
    p.add_argument(
        "--config", dest=f"{prefix}config", metavar="FILE", help="pipeline config (TOML)"
    )
    p.add_argument(
        "--set",
        dest=f"{prefix}set",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="override one config value (repeatable; a,b for a list)",
    )
    p.add_argument("--storage", dest=f"{prefix}storage", metavar="ROOT", help=STORAGE_HELP)
    p.add_argument(
        "--json",
        dest=f"{prefix}json",
        action="store_true",
        help="print a JSON summary of what was done on stdout (tables and messages on stderr)",
    )


def _subparsers(p: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    return [c for a in p._actions if isinstance(a, Subcommands) for c in a.choices.values()]


def _leaves(p: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """The parsers that run a command (``run`` itself does not: its flows do)."""
    children = _subparsers(p)
    return [leaf for c in children for leaf in _leaves(c)] if children else [p]


def merge_common(
    args: argparse.Namespace, parser: argparse.ArgumentParser | None = None
) -> argparse.Namespace:
    """The common options given before the command, joined with those given after it (both
    lists of --set are applied, the top-level ones first). --config or --storage given before
    and after it with two values is a usage error (`parser.error`; ValueError without one): one
    was once dropped without a word, as G3's options given twice were."""
    for name in ("config", "storage"):
        top, mine = getattr(args, f"top_{name}"), getattr(args, name)
        if top is not None and mine is not None and top != mine:
            message = f"--{name} given before and after the command ({top}, {mine}): give it once"
            if parser is None:
                raise ValueError(message)
            parser.error(message)
    args.config = args.config or args.top_config
    args.set = [*args.top_set, *args.set]
    args.storage = args.storage or args.top_storage
    args.json = args.json or args.top_json
    for name in ("top_config", "top_set", "top_storage", "top_json"):
        delattr(args, name)
    args.__dict__.pop("_given_once", None)
    return args


class StoreOnce(argparse._StoreAction):
    """An option that takes one value, refused when given twice: argparse would keep the last
    one silently (two --annotations folders: the first trip's frames stored unlabelled)."""

    def __call__(self, parser, namespace, values, option_string=None):
        given = namespace.__dict__.setdefault("_given_once", set())
        if self.dest in given:
            parser.error(f"{option_string} given twice: it takes one value")
        given.add(self.dest)
        super().__call__(parser, namespace, values, option_string)


def build_parser() -> argparse.ArgumentParser:
    """The whole command line; each command sets `func`, its command function."""
    p = argparse.ArgumentParser(
        prog="peduncle",
        description=DESCRIPTION,
        epilog=EXIT_CODES_HELP,
        formatter_class=HelpFormatter,
    )
    p.add_argument("--version", action=VersionAction, help="print the version and exit")
    _add_common(p, prefix="top_")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    # in this order in the help's command list
    adders = (_add_sim, _add_data, _add_models, _add_results, catalog.add_commands, _add_run)
    for add in (*adders, _add_study):
        add(sub)
    stack = [p]
    while stack:  # every parser formats its help alike
        parser = stack.pop()
        parser.formatter_class = HelpFormatter
        stack += _subparsers(parser)
    for leaf in _leaves(p):
        _add_common(leaf)
        leaf.epilog = EXIT_CODES_HELP
    stack = [p]
    while stack:  # every single-value option, once
        parser = stack.pop()
        for action in parser._actions:
            if type(action) is argparse._StoreAction:
                action.__class__ = StoreOnce
        stack += _subparsers(parser)
    return p
