"""The case study in Docker containers (``docker/run_case_study.sh``): build, fly, check the paper's figures
and the containers' healthchecks; and the healthcheck's probes (``docker/healthcheck.py``) without Docker.

The container test needs a reachable Docker engine (``.ci/docker.sh`` installs and starts one). Without one
it fails, naming what is missing, unless ``FF_SKIP_DOCKER=1`` says that this run deliberately has no Docker.
Ports 28000-28299 (containers), 34000-34299 (probes without Docker).
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ffcommon.mission import load_mission
from tests.e2e._acceptance import assert_case_study_metrics
from tests.onboard._agent_sitl import mission_copy

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "docker" / "run_case_study.sh"
MISSIONS = sorted([*(ROOT / "missions").glob("*.toml"), *(ROOT / "tests" / "missions").glob("*.toml")])


def _healthcheck():
    spec = importlib.util.spec_from_file_location("ff_healthcheck", ROOT / "docker" / "healthcheck.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


HC = _healthcheck()


def _engine_problem() -> str | None:
    """Why no Docker engine can be used here, or None."""
    if shutil.which("docker") is None:
        return "the docker client is not installed"
    probe = subprocess.run(["docker", "info"], capture_output=True, text=True, timeout=60)
    if probe.returncode != 0:
        return "no Docker engine reachable ('docker info': " + (probe.stderr.strip().splitlines() or ["?"])[-1] + ")"
    return None


@pytest.fixture(scope="module")
def engine() -> None:
    problem = _engine_problem()
    if problem is None:
        return
    if os.environ.get("FF_SKIP_DOCKER") == "1":
        pytest.skip(f"FF_SKIP_DOCKER=1: {problem}")
    pytest.fail(f"{problem}; run .ci/docker.sh (installs docker.io and starts dockerd), "
                "or set FF_SKIP_DOCKER=1 to skip the Docker test on purpose", pytrace=False)


@pytest.mark.docker
@pytest.mark.slow
@pytest.mark.timeout(1500)
def test_case_study_in_containers_meets_the_paper(engine: None, tmp_path: Path) -> None:
    out = Path(os.environ.get("FF_DOCKER_JSON") or tmp_path / "docker_case_study.json")
    env = dict(os.environ, FF_DOCKER_JSON=str(out))
    proc = subprocess.run(["bash", str(SCRIPT)], capture_output=True, text=True, timeout=1450, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    m = json.loads(out.read_text(encoding="utf-8"))
    assert m["passed"] is True
    assert_case_study_metrics(m)
    assert m["vehicles"] == 5
    for step in ("image_build_s", "init_s", "start_team_s", "flight_s", "team_exit_s"):
        assert m[step] >= 0.0, step
    assert m["image_bytes"] > 0
    for v in range(1, 6):  # the probes Docker kept: each agent answered past BOOT
        assert f"0 vehicle {v}: " in m[f"health_agent-{v}"], m[f"health_agent-{v}"]
    assert "0 simlink: running" in m["health_simlink"], m["health_simlink"]
    assert "docker case study: PASS" in proc.stdout


# -- the healthcheck without Docker ---------------------------------------------------------------
@pytest.mark.parametrize("path", MISSIONS, ids=lambda p: p.stem)
def test_healthcheck_reads_ports_as_the_mission_loader_does(path: Path) -> None:
    mission = load_mission(path)
    doc = HC.load_toml(str(path))
    for member in mission.team.members:
        assert HC.agent_endpoint(doc, member.id) == (member.host, member.gcs_port, mission.security.signing)
    port = HC.monitor_port(doc)
    used = {p for m in mission.team.members for p in (m.hil_port, m.gcs_port, m.zenoh_port)}
    assert port not in used


def test_healthcheck_finds_the_role_past_docker_init_and_interpreters() -> None:
    assert HC.role_argv(["/sbin/docker-init", "--", "onboard", "--id", "3"]) == ("onboard", ["--id", "3"])
    assert HC.role_argv(["/opt/formflight/bin/python3", "/opt/formflight/bin/onboard", "--id", "3"]) == \
        ("onboard", ["--id", "3"])
    assert HC.role_argv(["/bin/sh", "/opt/formflight/bin/simlink-gate", "M", "R"]) == ("simlink-gate", ["M", "R"])
    assert HC.role_argv(["python", "-m", "simlink.cli", "--mission", "M"]) == ("simlink", ["--mission", "M"])
    assert HC.option(["--mission=a.toml", "--id", "2"], "--mission") == "a.toml"
    ok, text = HC.check(["/sbin/docker-init", "--", "gcs", "run", "m.toml"])
    assert ok and "nothing to probe" in text


def test_probe_frame_is_a_heartbeat_the_agent_counts_as_badly_signed() -> None:
    from pymavlink.dialects.v20 import common as mavlink

    from ffcommon.mavsign import SignatureVerifier, Verdict

    for signed in (False, True):
        frame = HC.probe_frame(signed)
        msgs = mavlink.MAVLink(None).parse_buffer(frame) or []  # no key: pymavlink checks the CRC only
        assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
        assert msgs[0].type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER  # never the GCS's heartbeat
        assert msgs[0].get_srcComponent() == HC.PROBE_COMPONENT
        assert HC.heartbeats(frame) == [(HC.PROBE_SYSTEM, 0, 0)]
        verdict = SignatureVerifier(bytes(range(32))).check(frame)
        assert verdict is (Verdict.BAD_SIGNATURE if signed else Verdict.UNSIGNED)


@pytest.mark.parametrize("signed", [True, False], ids=["signed", "unsigned"])
def test_agent_probe_gets_the_servers_heartbeat(tmp_path: Path, signed: bool) -> None:
    base = 34000 if signed else 34010
    mission = mission_copy(tmp_path, "case_study.toml", base)
    subprocess.run([sys.executable, "-m", "groundstation.cli", "keys", str(mission)], check=True,
                   capture_output=True, timeout=120)
    flags = [] if signed else ["--no-signing"]
    server = subprocess.Popen([sys.executable, "-m", "onboard.gcs_server", "--mission", str(mission), "--id", "2",
                               "--staging", str(tmp_path / "staging"), *flags],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    argv = ["/sbin/docker-init", "--", "onboard", "--mission", str(mission), "--id", "2", *flags]
    try:
        assert "gcs_server: vehicle 2" in server.stdout.readline()
        ok, text = HC.check(argv)
        assert ok, text
        assert text == "vehicle 2: STANDBY, idle"
    finally:
        server.terminate()
        server.wait(timeout=30)
    ok, text = HC.probe_agent("127.0.0.1", base + 102, 2, signed, wait_s=1.5)  # nobody there now
    assert not ok and "no HEARTBEAT" in text


@pytest.mark.slow
def test_simlink_probe_hears_the_monitor_copy(tmp_path: Path) -> None:
    mission = mission_copy(tmp_path, "case_study.toml", 34100)
    port = HC.monitor_port(HC.load_toml(str(mission)))
    assert port == 34100
    argv = ["/bin/sh", "/opt/formflight/bin/simlink", "--mission", str(mission), "--monitor", f"127.0.0.1:{port}",
            "--start-timeout", "120"]
    sim = subprocess.Popen([sys.executable, "-m", "simlink.cli", *argv[2:]], stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120.0  # the simulator builds its world first (kernels from the cache)
        ok, text = False, ""
        while not ok and time.monotonic() < deadline and sim.poll() is None:
            ok, text = HC.check(argv)
        assert ok, text
        assert text.startswith("simlink: running (monitor copy on port 34100")
    finally:
        sim.terminate()
        sim.wait(timeout=30)
    ok, text = HC.probe_monitor(port, wait_s=1.5)
    assert not ok and "nothing on its monitor port" in text
