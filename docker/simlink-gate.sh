#!/bin/sh
# simlink behind the GCS's release file (see groundstation/external.py).
#
#   simlink-gate MISSION RUN_DIR [simlink options...]
#
# Waits for RUN_DIR/simulator.go (the simulated duration in s, written by
# `gcs run --external-team` once the whole timeline is scheduled), runs
# simlink in lockstep with the run folder layout the GCS expects, and stops
# it (SIGTERM: the ground-truth log is still closed) when RUN_DIR/simulator.stop
# appears. simlink also copies each vehicle's HEARTBEAT (1 Hz wall) to
# 127.0.0.1:<the mission's hil_base_port> (`ff-healthcheck monitor-port`),
# where the container's healthcheck listens for it (in the image only: without
# ff-healthcheck on PATH there is no monitor). Exits 0 when stopped on
# request, else with simlink's exit code.
set -eu
if [ "$#" -lt 2 ]; then
    echo "usage: simlink-gate MISSION RUN_DIR [simlink options...]" >&2
    exit 2
fi
mission="$1"
run="$2"
shift 2
if command -v ff-healthcheck >/dev/null 2>&1 && port="$(ff-healthcheck monitor-port "$mission")"; then
    set -- --monitor "127.0.0.1:$port" "$@"
fi
echo "simlink-gate: waiting for $run/simulator.go" >&2
while [ ! -s "$run/simulator.go" ]; do
    sleep 0.2
done
duration="$(cat "$run/simulator.go")"
echo "simlink-gate: released, $duration s simulated" >&2
simlink --mission "$mission" --lockstep --duration "$duration" --log "$run/groundtruth" \
    --json "$run/simlink.json" --quiet "$@" &
pid=$!
trap 'kill -TERM "$pid" 2>/dev/null || true' INT TERM
while kill -0 "$pid" 2>/dev/null; do
    if [ -e "$run/simulator.stop" ]; then
        echo "simlink-gate: stop requested" >&2
        kill -TERM "$pid" 2>/dev/null || true
        wait "$pid" || true
        exit 0
    fi
    sleep 0.2
done
rc=0
wait "$pid" || rc=$?
exit "$rc"
