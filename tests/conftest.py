"""Suite-wide settings: property tests are derandomized so every run tests the same cases.

``HYPOTHESIS_PROFILE=explore`` draws fresh examples (for hunting bugs locally).

Zenoh runs on a fleet process's runtime (``FLEET_ZENOH_RUNTIME``) in this process and in
the ones its tests start. Zenoh reads the setting once, when a process opens its first
session, and ``unjam run`` sets it for itself: without this, the test process's runtime
would depend on which test happened to open a session first.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

from agent.runtime.zenoh_config import FLEET_ZENOH_RUNTIME

os.environ.setdefault("ZENOH_RUNTIME", FLEET_ZENOH_RUNTIME)

settings.register_profile(
    "ci", derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile("explore", deadline=None, max_examples=1000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
