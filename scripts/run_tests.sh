#!/usr/bin/env bash
# The whole pytest suite with a private ROS domain; leaves no processes or /dev/shm segments.
set -uo pipefail
cd "$(dirname "$0")/.."
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( (RANDOM % 80) + 20 ))}"
export ROS_PYTHON_CHECK_FIELDS=1
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export MPLBACKEND=Agg
export PYTHONDONTWRITEBYTECODE=1
before=$(mktemp)
ls /dev/shm | sort > "$before" 2>/dev/null || true
nodes_pattern='nanopos_tools.cli.main|/lib/nanopos_[a-z]+/|test/support/'
pgrep -f "$nodes_pattern" | sort > "$before.pids" || true
python -m pytest "$@"
status=$?
# Every test stops what it starts; anything still running from this run is a harness bug: say so, end it.
leftover=$(comm -13 "$before.pids" <(pgrep -f "$nodes_pattern" | sort) | grep -v "^$$\$" || true)
if [ -n "$leftover" ]; then
  echo "run_tests: $(echo "$leftover" | wc -l) node process(es) left running by the tests; killing them" >&2
  echo "$leftover" | xargs -r kill -KILL 2>/dev/null || true
fi
rm -f "$before.pids"
# Fast DDS leaves shared-memory segments of processes that died; remove the ones this run made
# whose owners are gone (Fast DDS keeps a lock file per segment while a process holds it).
for entry in $(comm -13 "$before" <(ls /dev/shm 2>/dev/null | sort) 2>/dev/null); do
  case "$entry" in
    fastrtps_*|fastdds_*|sem.fastrtps_*|sem.fastdds_*) rm -f "/dev/shm/$entry" ;;
  esac
done
rm -f "$before"
exit $status
