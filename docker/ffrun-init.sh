#!/bin/sh
# ffrun-init: get the shared folder /ffrun ready for a compose run, then write the keys.
#
#   ffrun-init            (the `init` service of docker/compose.yaml)
#
# 1. /ffrun/case_study.toml: kept if present (docker/run_case_study.sh writes
#    one with its own ports); else the image's missions/case_study.toml with
#    keystore "/ffrun/keys";
# 2. a run folder /ffrun/run of an earlier run is moved to /ffrun/run-<time>
#    (`gcs run --external-team` and simlink-gate need a fresh one);
# 3. `gcs keys /ffrun/case_study.toml --force`: new signing keys and zenoh
#    certificates for this run (every other service starts after this one).
# Exit codes: 0 ready, 1 /ffrun not writable or the mission not usable, else gcs keys' code.
set -eu
root=/ffrun
mission="$root/case_study.toml"
say() { echo "ffrun-init: $*" >&2; }

if ! [ -w "$root" ]; then
    say "$root is not writable by uid $(id -u) (gid $(id -g)); a host folder given as FF_DATA must be" \
        "writable by that uid: chown $(id -u):$(id -g) FOLDER"
    exit 1
fi
if [ -s "$mission" ]; then
    say "using $mission"
else
    sed 's|^keystore = .*|keystore = "/ffrun/keys"|' /opt/formflight/missions/case_study.toml >"$mission.tmp"
    if ! grep -qx 'keystore = "/ffrun/keys"' "$mission.tmp"; then
        rm -f "$mission.tmp"
        say "could not set keystore = \"/ffrun/keys\" in the image's missions/case_study.toml"
        exit 1
    fi
    mv "$mission.tmp" "$mission"
    say "wrote $mission (the image's missions/case_study.toml, keystore /ffrun/keys)"
fi
if [ -e "$root/run" ]; then
    old="$root/run-$(date -u -r "$root/run" +%Y%m%dT%H%M%SZ)"
    mv "$root/run" "$old"
    say "moved the previous run to $old"
fi
exec gcs keys "$mission" --force
