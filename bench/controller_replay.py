"""Replay a run's observations through a controller and compare its outputs bit for bit.

    PYTHONPATH=A python bench/controller_replay.py record OUT.pkl [--scenario circle20]
        [--seed 0] [--method shaping] [--steps N]
    PYTHONPATH=B python bench/controller_replay.py compare OUT.pkl [--json]

``record`` runs the scenario in the batch runner with the controller of tree ``A`` and
keeps, for every robot, its configuration, each ``Observation`` its controller was given
and each output. ``compare`` steps a fresh ``Controller`` of tree ``B`` through the same
observations and counts the cycles whose outputs differ in any field but the timings
(command, success and status, slack, risk, ``D``, shape, active rows, constraint count,
stall), comparing arrays byte for byte (a zero's sign too); it also prints the thread
CPU time of the steps. Equal outputs for every cycle mean equal trajectories in the
batch runner. The file is a pickle: load only files you recorded.
"""

from __future__ import annotations

import argparse
import json
import pickle
import time
from typing import Any

import numpy as np

from agent.control.config import ControllerConfig
from agent.control.controller import Controller
from agent.control.types import ControlOutput, Observation
from agent.scenario import load_scenario
from sim_backend.runner import run

FIELDS = ("u", "success", "status", "delta", "risk", "D", "Q", "s", "active",
          "n_constraints", "stalled", "stall_s")  # fmt: skip


def _snapshot(out: ControlOutput) -> tuple[Any, ...]:
    return tuple(np.array(v) if isinstance(v, np.ndarray) else v
                 for v in (getattr(out, f) for f in FIELDS))  # fmt: skip


class _Recording:
    """A controller that keeps what it was given and what it answered."""

    def __init__(self, config: ControllerConfig, n: int, store: list[dict[str, Any]]) -> None:
        self._inner = Controller(config, n)
        self._entry: dict[str, Any] = {"config": config, "n": n, "obs": [], "out": []}
        store.append(self._entry)

    def step(self, obs: Observation) -> ControlOutput:
        self._entry["obs"].append(pickle.dumps(obs))  # as it is now (the runner owns it)
        out = self._inner.step(obs)
        self._entry["out"].append(_snapshot(out))
        return out

    def reset(self) -> None:
        self._inner.reset()


def record(path: str, scenario: str, seed: int, method: str, steps: int | None) -> int:
    s = load_scenario(scenario, seed=seed).with_options(method=method, steps=steps)
    store: list[dict[str, Any]] = []
    run(s, controller_factory=lambda config, n: _Recording(config, n, store))
    with open(path, "wb") as f:
        pickle.dump({"scenario": scenario, "seed": seed, "method": method,
                     "controllers": store}, f)  # fmt: skip
    return sum(len(e["obs"]) for e in store)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return True  # both NaN
    return type(a) is type(b) and bool(a == b)


def compare(path: str) -> dict[str, Any]:
    with open(path, "rb") as f:
        rec = pickle.load(f)
    cpu: list[float] = []
    differ = 0
    first: str | None = None
    for entry in rec["controllers"]:
        ctrl = Controller(entry["config"], entry["n"])
        for t, (obs, want) in enumerate(zip(entry["obs"], entry["out"], strict=True)):
            obs = pickle.loads(obs)
            c0 = time.thread_time()
            out = ctrl.step(obs)
            cpu.append(time.thread_time() - c0)
            bad = [f for f, w in zip(FIELDS, want, strict=True) if not _same(getattr(out, f), w)]
            if bad:
                differ += 1
                first = first or f"cycle {t}: {', '.join(bad)}"
    us = np.array(cpu) * 1e6
    p50, p99 = np.percentile(us, [50, 99])
    return {"scenario": rec["scenario"], "seed": rec["seed"], "method": rec["method"],
            "cycles": int(us.size), "differing_cycles": differ, "first_difference": first,
            "cpu_us": {"p50": float(p50), "p99": float(p99)}}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    r = sub.add_parser("record", help="run a scenario and keep its controllers' traffic")
    r.add_argument("out")
    r.add_argument("--scenario", default="circle20")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--method", default="shaping")
    r.add_argument("--steps", type=int, default=None)
    c = sub.add_parser("compare", help="replay a recording through this tree's controller")
    c.add_argument("recording")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    if args.command == "record":
        cycles = record(args.out, args.scenario, args.seed, args.method, args.steps)
        print(f"{cycles} controller cycles recorded in {args.out}")
        return
    result = compare(args.recording)
    if args.json:
        print(json.dumps(result))
        return
    print(f"{result['cycles']} cycles of {result['scenario']} (seed {result['seed']}, "
          f"{result['method']}): {result['differing_cycles']} differ"
          + (f", first at {result['first_difference']}" if result["first_difference"] else "")
          + f"; thread CPU p50 {result['cpu_us']['p50']:.1f} us, "
            f"p99 {result['cpu_us']['p99']:.1f} us")  # fmt: skip


if __name__ == "__main__":
    main()
