#!/usr/bin/env bash
# The paper's case study in Docker containers, checked against the paper.
#
#   docker/run_case_study.sh [--keep] [--no-build]
#
# 1. base image: $FF_BASE_IMAGE if set, else local/debian:bookworm, made by
#    docker/make_base_image.sh (debootstrap) unless it is there already (no
#    image registry is reachable on the CI machine);
# 2. builds the image with the compose file's build section (`build init`,
#    network host, BASE_IMAGE from FF_BASE_IMAGE);
# 3. writes the case-study mission with ports 28000-28999 and keystore
#    /ffrun/keys into a fresh shared folder (owned by the image's uid 10001),
#    then runs docker/compose.yaml's services: init (keys), simlink-gate and
#    five onboard agents, then `gcs run --external-team` in the foreground;
# 4. checks the metrics the e2e test checks (formation error <= 1e-3 m, no
#    collision, reconstruction < 1e-3 m within 2 s, all in target, leader
#    e_p RMS <= 0.0372 m, no vehicle lost) and that every agent and simlink
#    passed a healthcheck (docker/healthcheck.py);
# 5. removes the containers (always) and, unless --keep, the shared folder.
# --no-build flies an existing $FF_IMAGE instead of steps 1-2.
#
# Environment: FF_BASE_IMAGE (base image), FF_IMAGE (tag to build, default
# formflight:case-study), FF_DEBIAN_MIRROR (debootstrap mirror), FF_DATA
# (shared folder, default a fresh temporary one), FF_PORT_BASE (default 28000:
# HIL +i, GCS +100+i, zenoh +200+i), FF_DOCKER_JSON (write the step timings,
# the image size, the health results and the metrics there as one flat JSON object).
# Exit codes: 0 pass, 1 a metric failed or a step failed, 2 usage,
# 3 no Docker engine reachable.
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/.." && pwd)"
keep=0
build=1
for arg in "$@"; do
    case "$arg" in
        --keep) keep=1 ;;
        --no-build) build=0 ;;
        -h|--help) sed -n '2,29p' "$0"; exit 0 ;;
        *) echo "run_case_study: unknown argument '$arg' (try --help)" >&2; exit 2 ;;
    esac
done

say() { echo "run_case_study: $*" >&2; }
die() { say "FAIL: $*"; exit 1; }

declare -A timing=()
step_start=0
begin() { step_start=$(date +%s.%N); say "$1…"; }
end() {
    local secs
    secs=$(python3 -c "import sys; print(f'{float(sys.argv[2]) - float(sys.argv[1]):.1f}')" "$step_start" "$(date +%s.%N)")
    timing[$1]=$secs
    say "$1 took $secs s"
}

if ! docker info >/dev/null 2>&1; then
    say "no Docker engine reachable ('docker info' failed): install docker.io and start dockerd (see .ci/docker.sh)"
    exit 3
fi
if docker compose version >/dev/null 2>&1; then
    compose=(docker compose)
elif command -v docker-compose >/dev/null 2>&1; then
    compose=(docker-compose)
else
    say "neither 'docker compose' nor 'docker-compose' is installed (apt-get install docker-compose)"
    exit 3
fi

image="${FF_IMAGE:-formflight:case-study}"
base="${FF_BASE_IMAGE:-local/debian:bookworm}"
project="ffcase$$"
port="${FF_PORT_BASE:-28000}"
[[ "$port" =~ ^[0-9]+$ ]] && [ "$port" -ge 1024 ] && [ "$port" -le 65000 ] \
    || { say "FF_PORT_BASE must be a port number in 1024..65000, not '$port'"; exit 2; }
ca_copy="$here/ca-bundle.crt"
data="${FF_DATA:-}"
made_data=0
if [ -z "$data" ]; then
    data="$(mktemp -d /tmp/ff-docker.XXXXXX)"
    made_data=1
fi
data="$(cd "$data" && pwd)"
export FF_DATA="$data" FF_IMAGE="$image"
# with vfs, removing a container deletes a full file-system copy: minutes on a loaded machine
export COMPOSE_HTTP_TIMEOUT="${COMPOSE_HTTP_TIMEOUT:-900}" DOCKER_CLIENT_TIMEOUT="${DOCKER_CLIENT_TIMEOUT:-900}"

cleanup() {
    local rc=$?
    if [ -f "$data/compose.ps" ] || docker ps -aq --filter "label=com.docker.compose.project=$project" | grep -q .; then
        "${compose[@]}" -p "$project" -f "$here/compose.yaml" logs --no-color >"$data/compose.log" 2>&1 || true
        local t0 left
        t0=$(date +%s)
        "${compose[@]}" -p "$project" -f "$here/compose.yaml" down --remove-orphans >/dev/null 2>&1 || true
        left="$(docker ps -aq --filter "label=com.docker.compose.project=$project")"
        # shellcheck disable=SC2086
        [ -z "$left" ] || docker rm -f $left >/dev/null 2>&1 || true
        say "removed the containers in $(( $(date +%s) - t0 )) s"
    fi
    rm -f "$ca_copy"
    if [ "$keep" -eq 0 ] && [ "$made_data" -eq 1 ] && [ "$rc" -eq 0 ]; then
        rm -rf "$data"
    else
        say "shared folder kept: $data (compose.log has every container's output)"
    fi
    exit "$rc"
}
trap cleanup EXIT

# 1. base image
if [ "$build" -eq 0 ]; then
    docker image inspect "$image" >/dev/null 2>&1 || die "--no-build: no image $image"
    timing[base_image]=0
elif [ -z "${FF_BASE_IMAGE:-}" ]; then
    begin base_image
    FF_BASE_LOG="$data/debootstrap.log" bash "$here/make_base_image.sh" "$base" \
        || die "making the base image $base failed, see $data/debootstrap.log"
    end base_image
else
    timing[base_image]=0
    docker image inspect "$base" >/dev/null 2>&1 || say "base image $base is not here: the build pulls it"
fi
export FF_BASE_IMAGE="$base"

dc=("${compose[@]}" -p "$project" -f "$here/compose.yaml")

# 2. the formflight image (pip behind a TLS-intercepting proxy needs its CA bundle)
for bundle in "${PIP_CERT:-}" "${SSL_CERT_FILE:-}"; do
    if [ -n "$bundle" ] && [ -s "$bundle" ]; then
        cp "$bundle" "$ca_copy"
        break
    fi
done
if [ "$build" -eq 1 ]; then
    begin image_build
    # the classic builder: the engine's BuildKit is not needed, and a client without buildx refuses it
    DOCKER_BUILDKIT=0 COMPOSE_DOCKER_CLI_BUILD=0 "${dc[@]}" build init >"$data/build.log" 2>&1 \
        || die "building the image failed, see $data/build.log"
    end image_build
else
    timing[image_build]=0
fi
rm -f "$ca_copy"
image_bytes="$(docker image inspect --format '{{.Size}}' "$image")"
say "image $image: $(( image_bytes / 1000000 )) MB"

# 3. the case study in containers; the shared folder belongs to the image's user (uid 10001)
if [ "$(id -u)" -eq 0 ]; then
    chown 10001:10001 "$data"
else
    chmod 0777 "$data"  # cannot chown: let uid 10001 write (removing its files may then need root)
fi
sed -e "s/^hil_base_port = .*/hil_base_port = $port/" \
    -e "s/^gcs_base_port = .*/gcs_base_port = $((port + 100))/" \
    -e "s/^zenoh_base_port = .*/zenoh_base_port = $((port + 200))/" \
    -e 's|^keystore = .*|keystore = "/ffrun/keys"|' \
    "$root/missions/case_study.toml" >"$data/case_study.toml"
for key in "hil_base_port = $port" "gcs_base_port = $((port + 100))" "zenoh_base_port = $((port + 200))" \
           'keystore = "/ffrun/keys"'; do
    grep -qx "$key" "$data/case_study.toml" || die "could not set '$key' in the mission copy"
done

team=(simlink agent-1 agent-2 agent-3 agent-4 agent-5)
begin init
"${dc[@]}" run -T --no-deps init >"$data/init.log" 2>&1 || die "ffrun-init (gcs keys) failed, see $data/init.log"
end init
begin start_team
touch "$data/compose.ps"
"${dc[@]}" up -d --no-deps "${team[@]}" >"$data/up.log" 2>&1 \
    || die "starting simlink and the agents failed, see $data/up.log"
end start_team
begin flight
gcs_rc=0
timeout 900 "${dc[@]}" run -T --no-deps gcs 2>&1 | tee "$data/gcs.log" >&2 || gcs_rc=${PIPESTATUS[0]}
end flight
[ "$gcs_rc" -eq 0 ] || die "the GCS container exited with $gcs_rc"

begin team_exit
: >"$data/health.tsv"
for svc in "${team[@]}"; do
    cid="$("${dc[@]}" ps -a -q "$svc")"
    [ -n "$cid" ] || die "no container for $svc"
    rc="$(timeout 120 docker wait "$cid")" || die "$svc did not exit within 120 s after the flight"
    [ "$rc" -eq 0 ] || die "$svc exited with $rc"
    # Docker keeps a container's last five probes (exit code and output)
    printf '%s\t%s\n' "$svc" "$(docker inspect --format \
        '{{range .State.Health.Log}}{{.ExitCode}} {{.Output}}|{{end}}' "$cid" | tr '\n' ' ')" >>"$data/health.tsv"
done
end team_exit

# 4. the paper's figures (the same as tests/e2e/test_case_study.py)
metrics="$data/run/metrics.json"
[ -s "$metrics" ] || die "$metrics missing"
timings_json="{"
for k in "${!timing[@]}"; do timings_json+="\"${k}_s\": ${timing[$k]}, "; done
timings_json="${timings_json%, }}"
python3 - "$metrics" "$timings_json" "${FF_DOCKER_JSON:-}" "$data/health.tsv" "$image_bytes" <<'EOF'
import json
import sys

m = json.loads(open(sys.argv[1], encoding="utf-8").read())
health = dict(line.rstrip("\n").split("\t", 1) for line in open(sys.argv[4], encoding="utf-8") if "\t" in line)
probes = {svc: [p.strip() for p in log.split("|") if p.strip()] for svc, log in health.items()}


def passed(svc: str, text: str) -> bool:
    """Whether one of the container's kept probes passed and said ``text``."""
    return any(p.startswith("0 ") and text in p for p in probes.get(svc, []))


checks = [
    ("formation_error_m <= 1e-3", m["formation_error_m"] <= 1e-3),
    ("collisions == 0", m["collisions"] == 0),
    ("min_obstacle_clearance_m > 0", m["min_obstacle_clearance_m"] > 0.0),
    ("min_vehicle_separation_m > 1", m["min_vehicle_separation_m"] > 1.0),
    ("reconstruction_error_m < 1e-3", m["reconstruction_error_m"] < 1e-3),
    ("reconstruction_time_s <= 2", m["reconstruction_time_s"] <= 2.0),
    ("all_in_target", m["all_in_target"] is True),
    ("leader_e_p_rms <= 0.0372", m["leader_e_p_rms"] <= 0.0372),
    ("lost_vehicles == []", m["lost_vehicles"] == []),
    *((f"{svc} healthy (answered past BOOT)", passed(svc, f"vehicle {svc[-1]}: ")) for svc in sorted(probes)
      if svc.startswith("agent-")),
    ("simlink healthy (monitor HEARTBEAT heard)", passed("simlink", "simlink: running")),
]
for name, ok in checks:
    print(f"run_case_study: {'ok  ' if ok else 'FAIL'} {name}", file=sys.stderr)
out = {k: v for k, v in m.items() if isinstance(v, (int, float, bool, str))}
out.update(json.loads(sys.argv[2]))
out["image_bytes"] = int(sys.argv[5])
out.update({f"health_{svc}": " | ".join(p) for svc, p in probes.items()})
out["passed"] = all(ok for _, ok in checks)
if sys.argv[3]:
    with open(sys.argv[3], "w", encoding="utf-8") as f:
        json.dump(out, f, indent=1, sort_keys=True)
print(f"docker case study: {'PASS' if out['passed'] else 'FAIL'} formation {m['formation_error_m']:.2e} m, "
      f"reconstruction {m['reconstruction_error_m']:.2e} m in {m['reconstruction_time_s']:.2f} s, "
      f"leader e_p RMS {m['leader_e_p_rms']:.4f} m, collisions {m['collisions']}, "
      f"build {out.get('image_build_s', 0)} s, image {out['image_bytes'] / 1e6:.0f} MB, flight {out.get('flight_s', 0)} s")
sys.exit(0 if out["passed"] else 1)
EOF
