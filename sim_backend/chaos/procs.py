"""The processes of a run on test hosts: each started inside its host's namespace, its
stderr appended to ``<name>.log``, and started again as it was when a fault restarts it."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO

from agent.runtime.process_support import STACKS_SIGNAL

from .netns import Host

STACKS_WAIT_S = 1.0
"""How long a process that did not stop in time gets to write its stacks [s]."""


class HostProcess:
    """``argv`` run on ``host`` with ``env`` added to this process's environment."""

    def __init__(self, name: str, host: Host, argv: Sequence[str], log_dir: Path,
                 env: Mapping[str, str]) -> None:  # fmt: skip
        self.name = name
        self.host = host
        self.argv = list(argv)
        self.log_path = log_dir / f"{name}.log"
        self.env = dict(os.environ, **env)
        self.proc: subprocess.Popen[bytes] | None = None
        self.starts = 0
        self.killed = False
        """Killed by the run itself (a fault, or no exit in time)."""
        self.paused = False

    def start(self) -> None:
        log: IO[bytes] = open(self.log_path, "ab")
        try:
            self.proc = subprocess.Popen(self.host.exec(self.argv), stdin=subprocess.DEVNULL,
                                         stdout=subprocess.DEVNULL, stderr=log, env=self.env,
                                         start_new_session=True)  # fmt: skip
        finally:
            log.close()  # the child holds its own copy
        self.starts += 1
        self.killed = self.paused = False

    @property
    def pid(self) -> int:
        return -1 if self.proc is None else self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def send(self, sig: signal.Signals) -> None:
        if self.alive():
            assert self.proc is not None
            self.proc.send_signal(sig)
        if sig == signal.SIGSTOP:
            self.paused = True
        elif sig in (signal.SIGCONT, signal.SIGKILL):
            self.paused = False
        if sig == signal.SIGKILL:
            self.killed = True
            if self.proc is not None:
                self.proc.wait()

    def terminate(self) -> None:
        if self.paused:
            self.send(signal.SIGCONT)
        if self.alive():
            assert self.proc is not None
            self.proc.terminate()

    def wait_or_kill(self, deadline: float) -> int | None:
        """Its exit status once it left (SIGKILL after ``deadline`` [monotonic s], its
        stacks first); ``None`` if it was never started."""
        if self.proc is None:
            return None
        try:
            return self.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            self.killed = True
            self.proc.send_signal(STACKS_SIGNAL)
            try:
                return self.proc.wait(timeout=STACKS_WAIT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                return self.proc.wait()


__all__ = ["HostProcess"]
