# The case study in containers: simlink, five onboard agents and the GCS, all
# from one image, host networking, one shared folder /ffrun for the mission,
# the keys, the plan and the run. From a clean clone, nothing to edit:
#
#   docker compose -f docker/compose.yaml up --build
#   (Compose 1.x: docker-compose -f docker/compose.yaml up --build)
#
# Variables (all optional):
#   FF_BASE_IMAGE  base of the build (default python:3.11-slim-bookworm); with
#                  no registry: docker/make_base_image.sh, then
#                  FF_BASE_IMAGE=local/debian:bookworm
#   FF_IMAGE       the image's tag (default formflight:latest)
#   FF_DATA        a host folder to mount as /ffrun, writable by uid 10001
#                  (default: the named volume formflight-ffrun)
#
# `init` (ffrun-init) writes /ffrun/case_study.toml from the image's mission
# when it is missing (keystore /ffrun/keys), moves an earlier /ffrun/run
# aside and writes the keys. Then the agents (they answer the GCS at once,
# MAV_STATE_BOOT while they load their kernels) and simlink-gate (it waits
# for /ffrun/run/simulator.go) start; the GCS connects to the agents,
# uploads, schedules the whole timeline in vehicle time, releases the
# simulator, flies, lands, stops the simulator and writes
# /ffrun/run/metrics.json and the report. Every container then exits by itself.
#
# Health: the image's HEALTHCHECK probes the agents' MAVLink servers and
# simlink's monitor HEARTBEAT (docker/healthcheck.py); the one-shot init and
# gcs jobs have nothing to probe and run without it.
x-formflight: &formflight
  image: ${FF_IMAGE:-formflight:latest}
  network_mode: host
  volumes:
    - ${FF_DATA:-ffrun}:/ffrun
  working_dir: /ffrun
  restart: "no"
  init: true

x-after-init: &after-init
  depends_on:
    init:
      condition: service_completed_successfully

services:
  init:
    <<: *formflight
    # Only this service builds: the others use the image it tags (Compose
    # builds once, and does not try to pull an image that a service builds).
    build:
      context: ..
      dockerfile: Dockerfile
      network: host
      args:
        BASE_IMAGE: ${FF_BASE_IMAGE:-python:3.11-slim-bookworm}
    command: ["ffrun-init"]
    healthcheck:
      disable: true

  simlink:
    <<: [*formflight, *after-init]
    command: ["simlink-gate", "/ffrun/case_study.toml", "/ffrun/run"]

  agent-1:
    <<: [*formflight, *after-init]
    command: ["onboard", "--mission", "/ffrun/case_study.toml", "--id", "1",
              "--log", "/ffrun/run/agents", "--staging", "/ffrun/run/staging/vehicle_1"]
  agent-2:
    <<: [*formflight, *after-init]
    command: ["onboard", "--mission", "/ffrun/case_study.toml", "--id", "2",
              "--log", "/ffrun/run/agents", "--staging", "/ffrun/run/staging/vehicle_2"]
  agent-3:
    <<: [*formflight, *after-init]
    command: ["onboard", "--mission", "/ffrun/case_study.toml", "--id", "3",
              "--log", "/ffrun/run/agents", "--staging", "/ffrun/run/staging/vehicle_3"]
  agent-4:
    <<: [*formflight, *after-init]
    command: ["onboard", "--mission", "/ffrun/case_study.toml", "--id", "4",
              "--log", "/ffrun/run/agents", "--staging", "/ffrun/run/staging/vehicle_4"]
  agent-5:
    <<: [*formflight, *after-init]
    command: ["onboard", "--mission", "/ffrun/case_study.toml", "--id", "5",
              "--log", "/ffrun/run/agents", "--staging", "/ffrun/run/staging/vehicle_5"]

  gcs:
    <<: *formflight
    command: ["gcs", "run", "/ffrun/case_study.toml", "--out", "/ffrun/run", "--external-team",
              "--connect-timeout", "120"]
    healthcheck:
      disable: true
    depends_on:
      init:
        condition: service_completed_successfully
      simlink:
        condition: service_started
      agent-1:
        condition: service_started
      agent-2:
        condition: service_started
      agent-3:
        condition: service_started
      agent-4:
        condition: service_started
      agent-5:
        condition: service_started

volumes:
  ffrun:
    name: formflight-ffrun
