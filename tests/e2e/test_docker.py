"""The case study in Docker containers (``docker/run_case_study.sh``): build, fly, check the paper's figures.

Needs a reachable Docker engine (``.ci/docker.sh`` installs and starts one).
Without one the test fails, naming what is missing, unless ``FF_SKIP_DOCKER=1``
says that this run deliberately has no Docker. Ports 28000-28299.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.e2e._acceptance import assert_case_study_metrics

pytestmark = [pytest.mark.docker, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "docker" / "run_case_study.sh"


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
    for step in ("image_build_s", "keys_s", "start_team_s", "flight_s", "team_exit_s"):
        assert m[step] >= 0.0, step
    assert "docker case study: PASS" in proc.stdout
