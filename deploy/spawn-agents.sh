#!/usr/bin/env bash
# Start agents FIRST..LAST of a scenario on this host against a Zenoh router, one
# process each; stop them all on Ctrl-C. Usage:
#   deploy/spawn-agents.sh SCENARIO ROUTER_ENDPOINT FIRST LAST [extra unjam agent flags]
# e.g. deploy/spawn-agents.sh circle20 tcp/10.0.0.1:7447 0 9
set -euo pipefail
[ $# -ge 4 ] || { sed -n '2,5p' "$0"; exit 2; }
scenario=$1 router=$2 first=$3 last=$4
shift 4
pids=()
trap 'kill -TERM "${pids[@]}" 2>/dev/null; wait' INT TERM EXIT
for id in $(seq "$first" "$last"); do
  unjam agent --id "$id" --scenario "$scenario" --mode client --connect "$router" "$@" &
  pids+=($!)
done
wait
