"""Toxiproxy: latency, jitter, bandwidth limits and connection resets on TCP links.

Each agent host's TCP link to the hub's router goes through a proxy of its own
(``h<K>``) in the hub's namespace, when a plan injects such a fault: the host connects
to ``<hub>:<port of h<K>>``, the proxy forwards to the router. A fault is a *toxic* on
that proxy (both directions), added through Toxiproxy's HTTP API when it starts and
removed when it ends:

- ``latency`` adds ``latency`` ms (± ``jitter`` ms) to what passes each way;
- ``bandwidth`` limits each direction to ``rate`` KB/s;
- ``reset_peer`` resets every connection (and each new one) at once, until removed.

The server is Toxiproxy's own Go program at a pinned version
(:data:`VERSION`), built once from its Go module into a cache directory by
:func:`server_binary` (``python -m sim_backend.chaos.toxiproxy`` builds it and prints
its path; ``deploy/build-toxiproxy.sh`` runs that).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

from agent.errors import HostError

VERSION = "v2.11.0"
MODULE = "github.com/Shopify/toxiproxy/v2/cmd/server"
API_PORT = 8474
BUILD_TIMEOUT_S = 900.0
"""Deadline for building the server (about a minute on a loaded 2-core machine) [s]."""
BINARY_ENV = "UNJAM_TOXIPROXY"
"""A Toxiproxy server binary to use instead of the one built into the cache."""


def cache_dir() -> Path:
    root = os.environ.get("UNJAM_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "unjam")
    return Path(root) / f"toxiproxy-{VERSION}"


def server_binary(*, build: bool = True) -> Path:
    """The Toxiproxy server: ``$UNJAM_TOXIPROXY``, else the cached build, else (``build``)
    built now with ``go install MODULE@VERSION``; :class:`HostError` if it cannot be had."""
    given = os.environ.get(BINARY_ENV)
    if given:
        return Path(given)
    binary = cache_dir() / "toxiproxy-server"
    if binary.exists() or not build:
        if not binary.exists():
            raise HostError(command="toxiproxy", problem=f"not built: {binary} is missing "
                            "(python -m sim_backend.chaos.toxiproxy builds it)")  # fmt: skip
        return binary
    go = shutil.which("go") or ("/usr/local/go/bin/go" if os.path.exists("/usr/local/go/bin/go")
                                else None)  # fmt: skip
    if go is None:
        raise HostError(command="toxiproxy", problem="Go is needed to build it (apt-get "
                        "install golang-go), or set $UNJAM_TOXIPROXY to a server binary")
    binary.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=binary.parent) as tmp:
        env = dict(os.environ, GOBIN=tmp, GOFLAGS=(os.environ.get("GOFLAGS", "") +
                                                   " -buildvcs=false").strip())  # fmt: skip
        try:
            done = subprocess.run([go, "install", f"{MODULE}@{VERSION}"], env=env,
                                  capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            raise HostError(command=f"go install {MODULE}@{VERSION}",
                            problem=f"no build after {BUILD_TIMEOUT_S:g} s") from None
        if done.returncode != 0:
            raise HostError(command=f"go install {MODULE}@{VERSION}",
                            problem=done.stderr.strip()[-2000:] or "failed")  # fmt: skip
        os.replace(Path(tmp) / "server", binary)
    return binary


class ToxiproxyApi:
    """Toxiproxy's HTTP API at ``http://<host>:<port>``."""

    def __init__(self, host: str, port: int = API_PORT, timeout_s: float = 5.0) -> None:
        self.base = f"http://{host}:{port}"
        self.timeout_s = timeout_s

    def _call(self, method: str, path: str, body: dict[str, Any] | None = None) -> Any:
        data = None if body is None else json.dumps(body).encode()
        request = urllib.request.Request(self.base + path, data=data, method=method,
                                         headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(request, timeout=self.timeout_s) as reply:
                text = reply.read()
        except urllib.error.HTTPError as exc:
            detail = exc.read().decode(errors="replace").strip()
            raise HostError(command=f"toxiproxy {method} {path}",
                            problem=f"HTTP {exc.code}: {detail}") from None
        except (urllib.error.URLError, OSError) as exc:
            raise HostError(command=f"toxiproxy {method} {path}", problem=str(exc)) from None
        return json.loads(text) if text else None

    def wait_ready(self, deadline_s: float, alive: Any = None) -> None:
        """Until the API answers (:class:`HostError` after ``deadline_s``, or at once when
        ``alive()`` says the server died)."""
        end = time.monotonic() + deadline_s
        while True:
            try:
                self._call("GET", "/version")
                return
            except HostError as exc:
                if time.monotonic() > end or (alive is not None and not alive()):
                    raise HostError(command="toxiproxy", problem=f"its API did not answer: "
                                    f"{exc.problem}") from None  # fmt: skip
                time.sleep(0.1)

    def proxy(self, name: str, listen: str, upstream: str) -> None:
        self._call("POST", "/proxies", {"name": name, "listen": listen, "upstream": upstream,
                                        "enabled": True})  # fmt: skip

    def add_toxic(self, proxy: str, name: str, kind: str, attributes: dict[str, Any]) -> None:
        """Toxic ``kind`` on ``proxy``, both directions (``name``-up, ``name``-down)."""
        for stream in ("upstream", "downstream"):
            self._call("POST", f"/proxies/{proxy}/toxics", {
                "name": f"{name}-{stream}", "type": kind, "stream": stream, "toxicity": 1.0,
                "attributes": attributes})  # fmt: skip

    def remove_toxic(self, proxy: str, name: str) -> None:
        for stream in ("upstream", "downstream"):
            self._call("DELETE", f"/proxies/{proxy}/toxics/{name}-{stream}")


def main() -> int:
    """Build the server if need be; print its path."""
    try:
        print(server_binary())
    except HostError as exc:
        print(f"toxiproxy: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["API_PORT", "VERSION", "ToxiproxyApi", "server_binary"]
