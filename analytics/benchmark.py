"""``unjam bench analytics``: how long loading and every metric take against the MCAP floor.

The benchmark writes a synthetic fleet log (``analytics.synthetic``; 20 robots, 1 hour,
20 Hz by default: about 1.44 M ``RobotState`` messages) with the real
``agent.wire.mcap_log.LogWriter``, caches it under the system temp directory (writing
it takes a minute), then times

* every way this project or the mcap library reads all the file's messages without
  decoding a payload (:data:`BARE_READERS`): the mcap library's
  ``make_reader(f).iter_messages()`` (``bare_read_s``, kept under that name), its
  ``StreamReader(f).records``, and this project's ``agent.wire.mcap_log.read_log``;
  the fastest of them is the floor, ``floor_s`` (``floor_reader`` names it);
* ``analytics_s``: ``load_logs`` plus ``analyse`` (every metric of the report), run in
  a fresh child process whose peak resident memory (``VmHWM``) is ``peak_rss_mb``.

``ratio = analytics_s / floor_s``; the target is at most 2, with peak RSS < 2 GB.
Each timing is the best of ``repeat`` rounds, and every round runs each reader and the
analytics one after the other, so a change in the machine's speed reaches them alike.
"""

from __future__ import annotations

import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from agent.wire.mcap_log import LAYOUT_VERSION
from analytics import frames as f
from analytics.export import write_states_log
from analytics.synthetic import synthetic_run

GENERATOR_VERSION = 3
"""Bumped when the synthetic log changes, so cached logs are rewritten.

3: the log carries ``RobotState`` version 2 (the right of way's rank and stall flag),
as the current ``LogWriter`` writes it; logs of version 2 hold version-1 states, which
the loader upgrades on every read."""


@dataclass(frozen=True, kw_only=True, slots=True)
class BenchResult:
    """The numbers ``unjam bench analytics`` prints (and writes as JSON)."""

    messages: int
    state_messages: int
    robots: int
    minutes: float
    rate_hz: float
    file_mb: float
    bare_read_s: float
    floor_s: float
    floor_reader: str
    analytics_s: float
    load_s: float
    metrics_s: float
    ratio: float
    peak_rss_mb: float
    bare_msgs_per_s: float
    log: str
    reads_s: dict[str, float] = field(default_factory=dict)
    """Seconds of each of :data:`BARE_READERS` (best of the rounds)."""


def write_synthetic_log(
    path: str | Path, *, robots: int = 20, minutes: float = 60.0, rate_hz: float = 20.0,
    seed: int = 0,
) -> int:
    """Write a synthetic run (``analytics.synthetic``) as an unjam MCAP log, with a
    ``task_completed`` event per finished task; returns the messages written."""
    states, world = synthetic_run(robots=robots, duration_s=60.0 * minutes, rate_hz=rate_hz,
                                  seed=seed, trial=f"bench-{robots}x{minutes:g}min")  # fmt: skip
    done = states[f.TASKS_DONE].to_numpy()
    finished = np.r_[False, (np.diff(done) > 0) & (np.diff(states[f.ROBOT].to_numpy()) == 0)]
    events = states.loc[finished, [f.TRIAL, f.T_S, f.ROBOT, f.TASKS_DONE]]
    events = events.rename(columns={f.TASKS_DONE: f.VALUE}).assign(
        **{f.KIND: f.TASK_COMPLETED, f.DETAIL: ""}
    )
    return write_states_log(path, states, events=events, map_info=world)


def cached_log(*, robots: int, minutes: float, rate_hz: float, seed: int = 0,
               cache_dir: str | Path | None = None) -> Path:  # fmt: skip
    """The synthetic log for these sizes, written once into ``cache_dir`` (default: temp)."""
    folder = Path(cache_dir or Path(tempfile.gettempdir()) / "unjam-bench")
    folder.mkdir(parents=True, exist_ok=True)
    name = (f"analytics-r{robots}-m{minutes:g}-hz{rate_hz:g}-s{seed}"
            f"-l{LAYOUT_VERSION}-g{GENERATOR_VERSION}.mcap")  # fmt: skip
    path = folder / name
    if not path.exists():
        partial = folder / f".{name}.{os.getpid()}.partial"
        write_synthetic_log(partial, robots=robots, minutes=minutes, rate_hz=rate_hz, seed=seed)
        partial.replace(path)
    return path


def bare_read(path: str | Path) -> tuple[int, float]:
    """Messages in the file and seconds for a loop over the mcap reader decoding nothing."""
    from mcap.reader import make_reader

    start = time.perf_counter()
    count = 0
    with open(path, "rb") as stream:
        for _ in make_reader(stream).iter_messages():
            count += 1
    return count, time.perf_counter() - start


def stream_read(path: str | Path) -> tuple[int, float]:
    """Messages and seconds for the mcap library's ``StreamReader`` (file order, no index)."""
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    start = time.perf_counter()
    count = 0
    with open(path, "rb") as stream:
        for record in StreamReader(stream).records:
            count += isinstance(record, Message)
    return count, time.perf_counter() - start


def unjam_read(path: str | Path) -> tuple[int, float]:
    """Messages and seconds for ``read_log``, which analytics loads with: every message's
    times and payload bytes per channel, no payload decoded."""
    from agent.wire.mcap_log import read_log

    start = time.perf_counter()
    count = read_log(path).message_count
    return count, time.perf_counter() - start


BARE_READERS: dict[str, Callable[[str | Path], tuple[int, float]]] = {
    "mcap iter_messages": bare_read,
    "mcap StreamReader": stream_read,
    "unjam read_log": unjam_read,
}
"""Every reader of the floor: name -> function giving (messages, seconds)."""


def peak_rss_mb() -> float:
    """This process's peak resident memory [MB].

    Linux's ``VmHWM`` belongs to the process image, while ``ru_maxrss`` survives
    ``execve`` and so can report the memory of the parent that spawned this process.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def timed_analytics(path: str | Path) -> dict[str, float]:
    """Seconds to load ``path`` and to compute every metric, and this process's peak RSS."""
    from analytics.analysis import analyse
    from analytics.load import load_logs

    start = time.perf_counter()
    runs = load_logs([path])
    loaded = time.perf_counter()
    analysis = analyse(runs)
    done = time.perf_counter()
    return {
        "load_s": loaded - start,
        "metrics_s": done - loaded,
        "analytics_s": done - start,
        "peak_rss_mb": peak_rss_mb(),
        "state_messages": float(len(runs.states)),
        "robots": float(analysis.summary["robots"]),
    }


def _child(path: str) -> None:
    print(json.dumps(timed_analytics(path)))


def run_benchmark(*, robots: int = 20, minutes: float = 60.0, rate_hz: float = 20.0,
                  repeat: int = 1, cache_dir: str | Path | None = None) -> BenchResult:  # fmt: skip
    """Generate (or reuse) the log, then time the bare read and the analytics (best of
    ``repeat``); the analytics run in a child process so that its peak RSS is its own."""
    path = cached_log(robots=robots, minutes=minutes, rate_hz=rate_hz, cache_dir=cache_dir)
    reads = dict.fromkeys(BARE_READERS, math.inf)
    child: dict[str, float] = {}
    messages = 0
    for _ in range(max(1, repeat)):
        for name, reader in BARE_READERS.items():
            count, seconds = reader(path)
            if messages and count != messages:
                raise RuntimeError(f"{name} read {count} messages of {path}, another {messages}")
            messages = count
            reads[name] = min(reads[name], seconds)
        code = f"from analytics.benchmark import _child; _child({str(path)!r})"
        out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                             text=True)  # fmt: skip
        result = json.loads(out.stdout.strip().splitlines()[-1])
        if not child or result["analytics_s"] < child["analytics_s"]:
            child = result
    floor_reader = min(reads, key=reads.__getitem__)
    floor = reads[floor_reader]
    return BenchResult(
        messages=messages,
        state_messages=int(child["state_messages"]),
        robots=robots,
        minutes=minutes,
        rate_hz=rate_hz,
        file_mb=path.stat().st_size / 1e6,
        bare_read_s=reads["mcap iter_messages"],
        floor_s=floor,
        floor_reader=floor_reader,
        analytics_s=child["analytics_s"],
        load_s=child["load_s"],
        metrics_s=child["metrics_s"],
        ratio=child["analytics_s"] / floor,
        peak_rss_mb=child["peak_rss_mb"],
        bare_msgs_per_s=messages / reads["mcap iter_messages"],
        log=str(path),
        reads_s=reads,
    )


def as_json(result: BenchResult) -> str:
    return json.dumps(asdict(result), indent=2)


def as_text(result: BenchResult) -> str:
    reads = [f"  {name + ':':22s}{seconds:7.2f} s  ({result.messages / seconds / 1e3:.0f} k "
             "messages/s)" for name, seconds in result.reads_s.items()]  # fmt: skip
    return "\n".join([
        f"log: {result.log} ({result.file_mb:.1f} MB, {result.messages} messages, "
        f"{result.state_messages} robot states; {result.robots} robots, "
        f"{result.minutes:g} min at {result.rate_hz:g} Hz)",
        "every message read, no payload decoded:",
        *reads,
        f"floor:           {result.floor_s:7.2f} s  ({result.floor_reader})",
        f"load + metrics:  {result.analytics_s:7.2f} s  (load {result.load_s:.2f} s, metrics "
        f"{result.metrics_s:.2f} s)",
        f"ratio:           {result.ratio:7.2f}  (analytics / floor, target <= 2)",
        f"peak RSS:        {result.peak_rss_mb:7.0f} MB (target < 2048)",
    ])  # fmt: skip
