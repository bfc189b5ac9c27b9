"""``peduncle`` (the command line, in this process) that SIGKILLs itself at a chosen point.

    python -m tests.reliability._kill_runner POINT N -- ingest DIR --storage S ...

POINT is where the N-th time (counted over the whole run) ends the process with SIGKILL:

- ``none``: never (a plain run);
- ``write``: after the N-th batch of rows went into a temporary part;
- ``rename``: after the N-th part was renamed into place, before its key was removed from other
  partitions;
- ``committed``: after the N-th part (frames or ingest_errors) was committed;
- ``slow``: never; each commit sleeps N/10 s between the rename and the clean-up, so that two
  concurrent runs would interleave there if nothing serialised them.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from contextlib import contextmanager


def main(argv: list[str]) -> int:
    point, n = argv[0], int(argv[1])
    rest = argv[argv.index("--") + 1 :]
    from peduncle import storage as S

    seen = {"count": 0}

    def hit() -> None:
        seen["count"] += 1
        if seen["count"] == n:
            os.kill(os.getpid(), signal.SIGKILL)

    if point == "write":
        original = S.PartWriter.write_table

        def write_table(self, table):
            original(self, table)
            hit()

        S.PartWriter.write_table = write_table
    elif point in ("rename", "slow"):
        original_drop = S.Storage._drop_key

        def drop(self, name, key, keep):
            if keep is not None:
                if point == "rename":
                    hit()
                else:
                    time.sleep(n / 10)
            return original_drop(self, name, key, keep)

        S.Storage._drop_key = drop
    elif point == "committed":
        original_writer = S.Storage.writer

        @contextmanager
        def writer(self, *args, **kw):
            with original_writer(self, *args, **kw) as part:
                yield part
            hit()

        S.Storage.writer = writer
    elif point != "none":
        raise SystemExit(f"unknown point {point!r}")
    from peduncle.cli import main as cli

    return cli(rest)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
