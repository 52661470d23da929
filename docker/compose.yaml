# The case study in containers: simlink, five onboard agents and the GCS,
# all from one image, host networking, one shared folder (FF_DATA on the
# host, /ffrun inside) for the mission, the keys, the plan and the run.
#
#   FF_DATA=/abs/folder docker compose -f docker/compose.yaml up
#
# FF_DATA must hold the mission as case_study.toml with its keystore inside
# /ffrun (docker/run_case_study.sh writes one with ports 28000-28999).
# Start order: keys first; then the agents (they wait for the simulator's
# first frame) and simlink-gate (it waits for /ffrun/run/simulator.go); the
# GCS connects to the agents, uploads, schedules the whole timeline in
# vehicle time, releases the simulator, flies, lands, stops the simulator
# and writes /ffrun/run/metrics.json. Every container then exits by itself.
x-formflight: &formflight
  image: ${FF_IMAGE:-formflight:latest}
  network_mode: host
  volumes:
    - ${FF_DATA:?set FF_DATA to the shared host folder}:/ffrun
  working_dir: /ffrun
  restart: "no"
  init: true

x-agent: &agent
  <<: *formflight
  depends_on:
    keys:
      condition: service_completed_successfully

services:
  keys:
    <<: *formflight
    command: ["gcs", "keys", "/ffrun/case_study.toml", "--force"]

  simlink:
    <<: *formflight
    command: ["simlink-gate", "/ffrun/case_study.toml", "/ffrun/run"]
    depends_on:
      keys:
        condition: service_completed_successfully

  agent-1:
    <<: *agent
    command: ["onboard", "--mission", "/ffrun/case_study.toml", "--id", "1",
              "--log", "/ffrun/run/agents", "--staging", "/ffrun/run/staging/vehicle_1"]
  agent-2:
    <<: *agent
    command: ["onboard", "--mission", "/ffrun/case_study.toml", "--id", "2",
              "--log", "/ffrun/run/agents", "--staging", "/ffrun/run/staging/vehicle_2"]
  agent-3:
    <<: *agent
    command: ["onboard", "--mission", "/ffrun/case_study.toml", "--id", "3",
              "--log", "/ffrun/run/agents", "--staging", "/ffrun/run/staging/vehicle_3"]
  agent-4:
    <<: *agent
    command: ["onboard", "--mission", "/ffrun/case_study.toml", "--id", "4",
              "--log", "/ffrun/run/agents", "--staging", "/ffrun/run/staging/vehicle_4"]
  agent-5:
    <<: *agent
    command: ["onboard", "--mission", "/ffrun/case_study.toml", "--id", "5",
              "--log", "/ffrun/run/agents", "--staging", "/ffrun/run/staging/vehicle_5"]

  gcs:
    <<: *formflight
    command: ["gcs", "run", "/ffrun/case_study.toml", "--out", "/ffrun/run", "--external-team",
              "--connect-timeout", "120"]
    depends_on:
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
