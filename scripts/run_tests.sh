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
# Every process the tests start inherits this mark; what still carries it afterwards was left behind.
export NANOPOS_TEST_RUN="run-$$-$RANDOM"
python -m pytest "$@"
status=$?
leftover=""
for pid in $(pgrep -f 'python|/lib/nanopos_' || true); do
  [ "$pid" = "$$" ] && continue
  if { tr '\0' '\n' < "/proc/$pid/environ"; } 2>/dev/null | grep -qx "NANOPOS_TEST_RUN=$NANOPOS_TEST_RUN"; then
    leftover="$leftover $pid"
  fi
done
if [ -n "$leftover" ]; then
  echo "run_tests: node process(es)$leftover left running by the tests; ending them" >&2
  kill -KILL $leftover 2>/dev/null || true
fi
# Fast DDS leaves shared-memory segments of processes that died. Remove the ones this run made
# that no live process still maps or holds open: another run on this machine may be using the rest.
in_use=$(mktemp)
{ cat /proc/[0-9]*/maps 2>/dev/null | grep -o '/dev/shm/[^ ]*'
  ls -l /proc/[0-9]*/fd 2>/dev/null | grep -o '/dev/shm/[^ ]*'; } | sort -u > "$in_use"
for entry in $(comm -13 "$before" <(ls /dev/shm 2>/dev/null | sort) 2>/dev/null); do
  case "$entry" in
    fastrtps_*|fastdds_*|sem.fastrtps_*|sem.fastdds_*)
      base="/dev/shm/${entry%_el}"
      grep -qx -e "/dev/shm/$entry" -e "$base" "$in_use" || rm -f "/dev/shm/$entry" ;;
  esac
done
rm -f "$in_use"
rm -f "$before"
exit $status
