"""``peduncle`` (the command line, in this process) that SIGKILLs itself at a point of the
field-trip flow.

    python -m tests.reliability._flow_kill_runner POINT -- run field-trip --inbox DIR ...

POINT is where the first time ends the process with SIGKILL:

- ``none``: never (a plain run);
- ``points``: in build, right after the first recording's ``points`` part was committed (its
  ``rois`` part not written yet);
- ``model``: in training, when the first trained model's files (MiniInception's weights) are in
  its temporary artefact directory, before its manifest and the rename into place;
- ``export``: after the first model's detections were committed, half-way through writing its
  Foxglove MCAP (the second model not detected yet);
- ``report``: when the first report file's bytes are in its temporary file, before the rename;
- ``term-group``, ``kill-group``: in training, as MiniInception starts reading its crops, SIGTERM
  or SIGKILL to the whole process group (as ``timeout``, a terminal or systemd send; start the
  runner in a session of its own).
"""

from __future__ import annotations

import os
import signal
import sys
import time
from contextlib import contextmanager


def die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def main(argv: list[str]) -> int:
    point = argv[0]
    rest = argv[argv.index("--") + 1 :]
    if point == "points":
        from peduncle import storage as S

        original_writer = S.Storage.writer

        @contextmanager
        def writer(self, name, *args, **kw):
            with original_writer(self, name, *args, **kw) as part:
                yield part
            if name == "points":
                die()

        S.Storage.writer = writer
    elif point == "model":
        from peduncle import artefacts as A
        from peduncle.pepper_model import PEPPER_MODEL

        original_save = A.save

        def save(storage, name, version, write, manifest):
            def write_then_die(directory):
                write(directory)
                die()

            return original_save(
                storage,
                name,
                version,
                write if name == PEPPER_MODEL else write_then_die,
                manifest,
            )

        A.save = save
    elif point == "export":
        from peduncle import export as E

        class Writer(E.Writer):
            def finish(self):  # the messages are written, the summary and footer are not
                die()

        E.Writer = Writer
    elif point == "report":
        from peduncle import storage as S

        original_write_bytes = S.Storage.write_bytes

        def write_bytes(self, path, data):  # as Storage.atomic_write, up to the rename
            if "/reports/" not in path:
                return original_write_bytes(self, path, data)
            directory, name = path.rsplit("/", 1)
            os.makedirs(directory, exist_ok=True)
            with open(f"{directory}/{S.temp_name(name)}", "wb") as fh:
                fh.write(data)
            die()

        S.Storage.write_bytes = write_bytes
    elif point in ("term-group", "kill-group"):
        from peduncle_flows import train as FT

        original_stage = FT.LoggedProgress.stage
        signum = signal.SIGTERM if point == "term-group" else signal.SIGKILL

        def stage(self, text):
            original_stage(self, text)
            if self.kind == "miniinception" and text == "reading RoI crops":
                print(f"signalled at {time.time():.3f}", file=sys.stderr, flush=True)
                os.killpg(0, signum)

        FT.LoggedProgress.stage = stage
    elif point != "none":
        raise SystemExit(f"unknown point {point!r}")
    from peduncle.cli import main as cli

    return cli(rest)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
