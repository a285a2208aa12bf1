"""The fleet's wire: message encodings, Zenoh key expressions and the MCAP log layout.

Nothing here imports Zenoh, so the batch simulator and analytics can use all of it.
"""

from __future__ import annotations
