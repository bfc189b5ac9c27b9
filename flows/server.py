"""The embedded Prefect server a run starts when no PREFECT_API_URL names one: in a session of
its own, so that the signals sent to the command's process group reach the run alone."""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys
import threading
import types

_PRCTL = None  # libc's prctl, loaded before the fork (the child only calls it)
_SWAP = threading.Lock()


def _die_with_parent(parent: int) -> None:  # in the forked server child, before it execs
    _PRCTL(1, signal.SIGTERM)  # PR_SET_PDEATHSIG: SIGTERM once the forking thread ends
    if os.getppid() != parent:  # the parent died before that call
        os.kill(os.getpid(), signal.SIGTERM)


def embedded_server_in_own_session() -> None:
    """Start Prefect's embedded server (no PREFECT_API_URL) in a session of its own.

    A SIGTERM or Ctrl-C sent to the command's process group (``timeout``, a terminal,
    systemd's KillMode=control-group) otherwise ends the server too, while this process still
    needs it to record the crashed runs: every API call then retries against the dead server and
    the process hangs for minutes instead of exiting 143. Outside the group the server lives
    until Prefect stops it at exit; on Linux it is also sent SIGTERM when the thread that started
    it (the main thread: Prefect's first client) ends, so a SIGKILL leaves no server behind."""
    global _PRCTL
    from prefect.settings import PREFECT_API_URL

    if PREFECT_API_URL.value():
        return
    from prefect.server.api import server as S

    cls = S.SubprocessASGIServer
    if getattr(cls._run_uvicorn_command, "own_session", False):
        return
    original = cls._run_uvicorn_command
    kwargs: dict = {"start_new_session": True}
    if sys.platform == "linux":
        import ctypes

        _PRCTL = ctypes.CDLL(None, use_errno=True).prctl
        kwargs["preexec_fn"] = functools.partial(_die_with_parent, os.getpid())

    def run_uvicorn_command(self):  # Prefect's own command, its Popen given our kwargs
        popen = functools.partial(subprocess.Popen, **kwargs)
        with _SWAP:
            S.subprocess = types.SimpleNamespace(Popen=popen)
            try:
                return original(self)
            finally:
                S.subprocess = subprocess

    run_uvicorn_command.own_session = True
    cls._run_uvicorn_command = run_uvicorn_command
