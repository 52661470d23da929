#!/usr/bin/env bash
# CI: the Docker case study (issue 8). Installs the engine, starts dockerd
# (vfs storage: no overlay on the CI machine), runs tests/e2e/test_docker.py,
# and always stops the dockerd it started, by pid. Needs root.
#
# Proposed for .ci/run:  .ci/docker.sh || rc=1
# (and run the main pytest with FF_SKIP_DOCKER=1 or -m 'not docker').
set -uo pipefail
cd "$(dirname "$0")/.."
log_dir="$(mktemp -d /tmp/ff-ci-docker.XXXXXX)"
t0=$(date +%s)

if ! command -v dockerd >/dev/null || ! command -v debootstrap >/dev/null || ! command -v docker-compose >/dev/null; then
    { apt-get update && apt-get install -y docker.io debootstrap docker-compose; } >"$log_dir/apt.log" 2>&1 \
        || { echo "docker.sh: apt-get install failed, see $log_dir/apt.log"; exit 1; }
fi
t_apt=$(date +%s)

dockerd_pid=""
stop_dockerd() {
    if [ -n "$dockerd_pid" ] && kill -0 "$dockerd_pid" 2>/dev/null; then
        kill -TERM "$dockerd_pid"
        for _ in $(seq 1 30); do kill -0 "$dockerd_pid" 2>/dev/null || break; sleep 1; done
        kill -0 "$dockerd_pid" 2>/dev/null && kill -KILL "$dockerd_pid"
        wait "$dockerd_pid" 2>/dev/null
        echo "docker.sh: stopped dockerd (pid $dockerd_pid)"
    fi
}
trap stop_dockerd EXIT

if docker info >/dev/null 2>&1; then
    echo "docker.sh: a Docker engine runs already; using it"
else
    dockerd --storage-driver=vfs >"$log_dir/dockerd.log" 2>&1 &
    dockerd_pid=$!
    echo "docker.sh: started dockerd (pid $dockerd_pid, log $log_dir/dockerd.log)"
    for _ in $(seq 1 60); do docker info >/dev/null 2>&1 && break; sleep 1; done
    docker info >/dev/null 2>&1 || { echo "docker.sh: dockerd did not come up, see $log_dir/dockerd.log"; exit 1; }
fi
t_engine=$(date +%s)

FF_DOCKER_JSON="$log_dir/docker_case_study.json" python3 -m pytest -q -p no:cacheprovider tests/e2e/test_docker.py
rc=$?
t_end=$(date +%s)
echo "docker.sh: apt $((t_apt - t0)) s, engine $((t_engine - t_apt)) s, test $((t_end - t_engine)) s, total $((t_end - t0)) s"
[ -s "$log_dir/docker_case_study.json" ] && echo "docker.sh: figures in $log_dir/docker_case_study.json"
exit "$rc"
