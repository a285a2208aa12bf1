"""The reaper: removes a run's hosts and processes when the process that made them dies.

:func:`start_reaper` starts ``python -m sim_backend.chaos.reaper TAG`` in a session of
its own (so a Ctrl-C or a kill of the run's process group does not reach it), its stdin
the read end of a pipe whose only write end the run holds. It blocks reading. When the
run ends normally it closes the pipe after its own orderly shutdown; when it dies in any
way (SIGKILL included) the kernel closes it. Either way the reaper reads end-of-file,
kills whatever of the run is left (:func:`~sim_backend.chaos.netns.reap`), deletes the
namespaces, prints what it removed and exits.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import IO

from .netns import reap

REAP_TIMEOUT_S = 60.0
"""How long the run waits for its reaper once it closed the pipe [s]."""


class Reaper:
    """A running reaper of run ``tag`` (see the module docstring)."""

    def __init__(self, tag: str, log_path: Path, python: str = sys.executable) -> None:
        self.tag = tag
        self._log: IO[bytes] = open(log_path, "wb")
        self.proc = subprocess.Popen([python, "-m", "sim_backend.chaos.reaper", tag],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self._log, start_new_session=True)  # fmt: skip

    def finish(self) -> dict[str, int]:
        """Close the pipe, wait for the reaper to remove what is left; what it removed
        (``processes``, ``namespaces``)."""
        try:  # communicate() closes the pipe, then reads what the reaper says
            out, _ = self.proc.communicate(timeout=REAP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.communicate()
            out = b""
        finally:
            self._log.close()
        if self.proc.returncode != 0 or not out:  # it died or hung: the run reaps itself
            killed, removed = reap(self.tag)
            return {"processes": killed, "namespaces": removed, "reaper_failed": 1}
        try:
            data = json.loads(out or b"{}")
            return {str(k): int(v) for k, v in data.items()}
        except ValueError:
            return {}


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1:
        print("usage: python -m sim_backend.chaos.reaper TAG", file=sys.stderr)
        return 2
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # only the pipe's end stops it
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    while sys.stdin.buffer.read(4096):
        pass
    killed, removed = reap(args[0])
    print(json.dumps({"processes": killed, "namespaces": removed}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
