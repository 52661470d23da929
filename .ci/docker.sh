#!/usr/bin/env bash
# The Docker case study (issue 8) alone: installs and starts a Docker engine with
# .ci/engine.sh (the same functions .ci/run uses), runs tests/e2e/test_docker.py,
# and always stops the dockerd it started, by pid. Needs root.
set -uo pipefail
cd "$(dirname "$0")/.."
log_dir="$(mktemp -d /tmp/ff-ci-docker.XXXXXX)"
t0=$(date +%s)

. .ci/engine.sh
start_docker_engine || exit 1
trap stop_docker_engine EXIT
t_engine=$(date +%s)

FF_DOCKER_JSON="$log_dir/docker_case_study.json" python3 -m pytest -q -p no:cacheprovider tests/e2e/test_docker.py
rc=$?
t_end=$(date +%s)
echo "docker.sh: engine $((t_engine - t0)) s (install included), test $((t_end - t_engine)) s, total $((t_end - t0)) s"
[ -s "$log_dir/docker_case_study.json" ] && echo "docker.sh: figures in $log_dir/docker_case_study.json"
exit "$rc"
