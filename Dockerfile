# One image for every formflight role: `gcs ...`, `simlink ...`, `onboard ...`
# (and `simlink-gate ...`, the simulator behind the GCS's release file, see
# docker/compose.yaml and docs/docker.md).
#
# Anywhere with a registry:   docker build -t formflight .
# Offline (no registry here): docker build --network host \
#     --build-arg BASE_IMAGE=local/debian:bookworm -t formflight .
# (docker/run_case_study.sh makes local/debian:bookworm with debootstrap.)
#
# Behind a TLS-intercepting proxy put its CA bundle at docker/ca-bundle.crt
# (run_case_study.sh does, from $PIP_CERT or $SSL_CERT_FILE); pip uses it
# during the build only.
#
# Few instructions, the metadata ones first, on purpose: with the vfs storage
# driver every instruction copies the whole file system, so nothing follows
# the (big) install layer.
ARG BASE_IMAGE=python:3.11-slim-bookworm
FROM ${BASE_IMAGE}
ENV PATH=/opt/formflight/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    MPLBACKEND=Agg \
    MPLCONFIGDIR=/tmp/matplotlib \
    NUMBA_CACHE_DIR=/opt/formflight/numba-cache
WORKDIR /ffrun
CMD ["gcs", "--help"]

COPY . /src

# A bare Debian base (debootstrap) has no Python: bookworm's python3 is 3.11.
# python:3.11 images have it already and skip apt.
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
    /opt/formflight/bin/python /src/docker/warm_numba.py /src/missions/case_study.toml; \
    chmod -R a+rwX /opt/formflight/numba-cache; \
    rm -rf /src; \
    /opt/formflight/bin/gcs --version
