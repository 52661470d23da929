#!/usr/bin/env bash
# Make a Debian bookworm base image without an image registry.
#
#   docker/make_base_image.sh [TAG]        (default TAG: local/debian:bookworm)
#
# debootstrap --variant=minbase from the Debian mirror apt already uses
# (or $FF_DEBIAN_MIRROR), then `docker import`. Does nothing when TAG exists.
# Needs root (debootstrap) and the debootstrap package. Build on it with
#   FF_BASE_IMAGE=local/debian:bookworm docker compose -f docker/compose.yaml up --build
# (docs/docker.md). Exit codes: 0 made or present, 1 failed.
#
# An image of TAG without the label formflight.base=2 is made again: earlier
# versions imported the root folder with mode 0700 (mktemp's), which shuts
# every user but root out of the whole file system.
set -euo pipefail

tag="${1:-local/debian:bookworm}"
say() { echo "make_base_image: $*" >&2; }

label="$(docker image inspect --format '{{index .Config.Labels "formflight.base"}}' "$tag" 2>/dev/null || true)"
if [ "$label" = 2 ]; then
    say "$tag present"
    exit 0
elif docker image inspect "$tag" >/dev/null 2>&1; then
    say "$tag was made by an earlier version (its / is closed to non-root users): making it again"
fi
command -v debootstrap >/dev/null || { say "debootstrap is not installed (apt-get install debootstrap)"; exit 1; }

mirror="${FF_DEBIAN_MIRROR:-}"
if [ -z "$mirror" ] && [ -f /etc/apt/sources.list.d/debian.sources ]; then
    mirror="$(awk '/^URIs:/ {print $2; exit}' /etc/apt/sources.list.d/debian.sources)"
fi
if [ -z "$mirror" ] && [ -f /etc/apt/sources.list ]; then
    mirror="$(awk '$1 == "deb" && $0 !~ /security/ {print $2; exit}' /etc/apt/sources.list)"
fi
mirror="${mirror:-http://deb.debian.org/debian}"

rootfs="$(mktemp -d /tmp/ff-rootfs.XXXXXX)"
log="${FF_BASE_LOG:-$rootfs.log}"
trap 'rm -rf "$rootfs"' EXIT
say "debootstrap bookworm from $mirror (log: $log)"
if ! debootstrap --variant=minbase bookworm "$rootfs" "$mirror" >"$log" 2>&1; then
    say "debootstrap failed, see $log"
    exit 1
fi
chmod 0755 "$rootfs"  # mktemp made it 0700: the image's / would shut out every user but root
tar -C "$rootfs" -c . | docker import --change 'LABEL formflight.base=2' - "$tag" >/dev/null
say "made $tag"
