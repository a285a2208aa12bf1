"""Suite-wide settings: property tests are derandomized so every run tests the same cases.

``HYPOTHESIS_PROFILE=explore`` draws fresh examples (for hunting bugs locally).
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci", derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile("explore", deadline=None, max_examples=1000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
