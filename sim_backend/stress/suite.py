"""One generated layout of the stress suite: ``generate(family, seed)``.

A family's generator draws a plan from the seed (its own stream per family), the plan
is written as scenario TOML and parsed by the project's scenario parser, which also
validates it (starts and goals inside the bounds, clear of obstacles and of each
other) and draws any ``[generate]`` robots or obstacles from the same seed. The time
limit is then set by one rule, for every family alike::

    time limit = max over robots of (TIME_FACTOR * route / v_max) + TIME_MARGIN_S

where a robot's route is the polyline from its start through the crossing or the door
centres it passes to its goal (the straight line where it passes none), and ``v_max``
its own speed bound. The TOML text with that step count is the layout: ``unjam sim``
on it replays the run exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agent.scenario import Scenario, parse_scenario

from .families import FAMILIES, FLEETS, GENERATORS
from .layout import Plan, render_toml

TIME_FACTOR = 3.0
"""The time limit allows this many times each route's length at full speed..."""
TIME_MARGIN_S = 30.0
"""... plus this [s]."""
FAMILY_STREAMS: dict[str, int] = {name: k + 1 for k, name in enumerate(FAMILIES)}
"""Each family draws from its own random stream: ``default_rng([seed, stream])``."""


@dataclass(frozen=True, kw_only=True, slots=True)
class Layout:
    """A generated layout: ``family``, ``seed``, ``kind`` (e.g. ``"junction-t"``), a
    one-line ``summary``, the scenario ``toml`` text, the parsed ``scenario`` and its
    ``time_limit_s``."""

    family: str
    seed: int
    kind: str
    summary: str
    toml: str
    scenario: Scenario
    time_limit_s: float

    @property
    def name(self) -> str:
        return f"{self.family}:{self.seed}"


def generate(family: str, seed: int) -> Layout:
    """The layout of ``family`` drawn from ``seed`` (the same for the same seed)."""
    if family not in GENERATORS:
        raise ValueError(f"no stress family {family!r} (known: {', '.join(FAMILIES)})")
    if seed < 0:
        raise ValueError("seed must be >= 0")
    rng = np.random.default_rng([seed, FAMILY_STREAMS[family]])
    plan = GENERATORS[family](rng, FLEETS[family])
    name = f"stress-{family}-{seed}"
    draft = parse_scenario(_text(plan, family, seed, name, 1, 0.0), source=name)
    limit = time_limit_s(plan, draft)
    steps = math.ceil(limit / draft.world.dt - 1e-9)
    text = _text(plan, family, seed, name, steps, limit)
    return Layout(family=family, seed=seed, kind=plan.kind, summary=plan.summary, toml=text,
                  scenario=parse_scenario(text, source=name), time_limit_s=steps * draft.world.dt)


def time_limit_s(plan: Plan, scenario: Scenario) -> float:
    """The time limit [s] of the module docstring's rule; the plan's explicit robots come
    first in the parsed scenario, the parser's generated ones after them."""
    worst = 0.0
    for k, r in enumerate(scenario.robots):
        route = plan.robots[k].route_m() if k < len(plan.robots) else math.dist(r.start, r.goal)
        worst = max(worst, TIME_FACTOR * route / r.v_max)
    return worst + TIME_MARGIN_S


def _text(plan: Plan, family: str, seed: int, name: str, steps: int, limit: float) -> str:
    header = [
        f"unjam bench stress layout {family}:{seed} ({plan.kind}): {plan.summary}.",
        f"Time limit {limit:.1f} s = max over robots of {TIME_FACTOR:g} x route / v_max "
        f"+ {TIME_MARGIN_S:g} s.",
        f"Written by `unjam bench stress --dump {family}:{seed} FILE`; replay with "
        "`unjam sim FILE --shaping on|off`.",
    ]
    return render_toml(plan, FLEETS[family], name=name, seed=seed, steps=steps, header=header)
