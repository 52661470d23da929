# Sourced by .ci/run: start and stop a Docker engine for the Docker tests (see docs/docker.md).
# ENVIRONMENT: the engine is not preinstalled; as root, docker.io runs with the vfs storage driver.

FF_DOCKERD_PID=""

start_docker_engine() {
    if docker info >/dev/null 2>&1; then
        echo "ci: a Docker engine runs already"
        return 0
    fi
    if ! command -v dockerd >/dev/null || ! command -v debootstrap >/dev/null || ! command -v docker-compose >/dev/null; then
        { apt-get update && apt-get install -y docker.io debootstrap docker-compose; } >/tmp/ff-ci-apt.log 2>&1 \
            || { echo "ci: apt-get install of docker.io failed (see /tmp/ff-ci-apt.log)"; return 1; }
    fi
    dockerd --storage-driver=vfs >/tmp/ff-ci-dockerd.log 2>&1 &
    FF_DOCKERD_PID=$!
    for _ in $(seq 1 60); do docker info >/dev/null 2>&1 && break; sleep 1; done
    if ! docker info >/dev/null 2>&1; then
        echo "ci: dockerd did not come up (see /tmp/ff-ci-dockerd.log)"
        stop_docker_engine
        return 1
    fi
    echo "ci: started dockerd (pid $FF_DOCKERD_PID)"
}

stop_docker_engine() {
    if [ -n "$FF_DOCKERD_PID" ] && kill -0 "$FF_DOCKERD_PID" 2>/dev/null; then
        kill -TERM "$FF_DOCKERD_PID"
        for _ in $(seq 1 30); do kill -0 "$FF_DOCKERD_PID" 2>/dev/null || break; sleep 1; done
        kill -0 "$FF_DOCKERD_PID" 2>/dev/null && kill -KILL "$FF_DOCKERD_PID"
        wait "$FF_DOCKERD_PID" 2>/dev/null
        echo "ci: stopped dockerd (pid $FF_DOCKERD_PID)"
        FF_DOCKERD_PID=""
    fi
}
