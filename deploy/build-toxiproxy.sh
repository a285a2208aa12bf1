#!/bin/sh
# Build Toxiproxy's server (pinned version, from its Go module) into unjam's cache
# directory, once, and print its path: what `unjam chaos` runs when a plan injects
# latency, bandwidth limits or connection resets on TCP links. Needs Go.
set -eu
cd "$(dirname "$0")/.."
exec "${PYTHON:-python3}" -m sim_backend.chaos.toxiproxy
