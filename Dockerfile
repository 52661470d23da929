# One image for every formflight role: `gcs ...`, `simlink ...`, `onboard ...`
# (and `simlink-gate ...`, the simulator behind the GCS's release file, and
# `ffrun-init`, which readies the shared folder; see docker/compose.yaml and
# docs/docker.md).
#
# The usual way: docker compose -f docker/compose.yaml up --build
# Alone, with a registry: docker build -t formflight .
# Offline (no registry):  docker/make_base_image.sh && docker build --network host \
#     --build-arg BASE_IMAGE=local/debian:bookworm -t formflight .
#
# Behind a TLS-intercepting proxy put its CA bundle at docker/ca-bundle.crt
# (run_case_study.sh does, from $PIP_CERT or $SSL_CERT_FILE); pip uses it
# during the build only.
#
# Few instructions, the metadata ones first, on purpose: with the vfs storage
# driver every instruction copies the whole file system, so only USER (which
# must come after the root RUN) follows the (big) install layer.
ARG BASE_IMAGE=python:3.11-slim-bookworm
FROM ${BASE_IMAGE}
ENV PATH=/opt/formflight/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    MPLBACKEND=Agg \
    MPLCONFIGDIR=/tmp/matplotlib \
    NUMBA_CACHE_DIR=/opt/formflight/numba-cache
WORKDIR /ffrun
# Agents: their MAVLink server answers a probe and is past BOOT; simlink: its
# 1 Hz monitor HEARTBEAT arrives (docker/healthcheck.py says how and why).
# The start period covers a cold compile of the kernels (300 s, the GCS's
# limit for a vehicle that keeps booting).
HEALTHCHECK --interval=15s --timeout=8s --start-period=300s --retries=3 \
    CMD ["python3", "-I", "-S", "/opt/formflight/bin/ff-healthcheck"]
CMD ["gcs", "--help"]

COPY . /src

# A bare Debian base (debootstrap) has no Python: bookworm's python3 is 3.11.
# python:3.11 images have it already and skip apt.
# The kernels are compiled here, by the same commands `gcs run` uses, into the
# cache folder keyed by the installed sources (ffcommon/kernelcache.py): the
# containers run the same sources on the same CPU, so they load them.
RUN set -eux; \
    if ! python3 -c 'import sys, venv, ensurepip; assert sys.version_info >= (3, 11)' 2>/dev/null; then \
        apt-get update; \
        apt-get install -y --no-install-recommends python3 python3-venv ca-certificates; \
        apt-get clean; \
        rm -rf /var/lib/apt/lists/*; \
    fi; \
    if [ -s /src/docker/ca-bundle.crt ]; then export PIP_CERT=/src/docker/ca-bundle.crt; fi; \
    python3 -m venv /opt/formflight; \
    /opt/formflight/bin/pip install --no-cache-dir --disable-pip-version-check /src; \
    install -m 0755 /src/docker/simlink-gate.sh /opt/formflight/bin/simlink-gate; \
    install -m 0755 /src/docker/ffrun-init.sh /opt/formflight/bin/ffrun-init; \
    install -m 0755 /src/docker/healthcheck.py /opt/formflight/bin/ff-healthcheck; \
    cp -r /src/missions /opt/formflight/missions; \
    groupadd --gid 10001 formflight; \
    useradd --uid 10001 --gid 10001 --create-home --home-dir /home/formflight --shell /bin/sh formflight; \
    /opt/formflight/bin/onboard --mission /opt/formflight/missions/case_study.toml --id 1 --prepare-only; \
    /opt/formflight/bin/simlink --mission /opt/formflight/missions/case_study.toml --prepare-only; \
    chown -R 10001:10001 /opt/formflight/numba-cache /ffrun; \
    rm -rf /src; \
    /opt/formflight/bin/gcs --version

USER 10001:10001
