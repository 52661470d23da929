"""``simlink`` command line: bad missions and bad options give one clear line and the documented exit code.

Ports 20700-20799.
"""

from __future__ import annotations

import re
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ffcommon.mission import load_mission
from simlink import cli
from tests.simlink._sitl import CASE_STUDY, ROOT


def _edit(tmp_path: Path, pattern: str, replacement: str, name: str = "bad.toml") -> Path:
    text = CASE_STUDY.read_text(encoding="utf-8")
    new, n = re.subn(pattern, replacement, text, count=1, flags=re.MULTILINE)
    assert n == 1, f"pattern {pattern!r} not in case_study.toml"
    path = tmp_path / name
    path.write_text(new, encoding="utf-8")
    return path


def _non_convex(tmp_path: Path) -> Path:
    pillar = next(o for o in load_mission(CASE_STUDY).obstacles if o.name == "pillar")
    c = pillar.vertices.mean(axis=0)
    return _edit(tmp_path, r'(name = "pillar"\nvertices_m = \[)', r"\1 " + f"[{c[0]}, {c[1]}, {c[2]}],")


BAD_MISSIONS = {
    "missing field": (lambda p: _edit(p, r"^mass_kg = .*$", ""), "vehicle.mass_kg", "missing"),
    "wrong type": (lambda p: _edit(p, r"^mass_kg = .*$", 'mass_kg = "heavy"'), "vehicle.mass_kg", "expected a number"),
    "negative mass": (lambda p: _edit(p, r"^mass_kg = .*$", "mass_kg = -0.74"), "vehicle.mass_kg", "> 0"),
    "non-convex obstacle": (_non_convex, "vertices_m", "not convex"),
    "unknown vehicle in graph": (lambda p: _edit(p, r"^edges = \[\[1, 2\]", "edges = [[1, 9]"), "graph.edges[0]",
                                 "vehicle 9"),
    "not TOML": (lambda p: _edit(p, r"^\[team\]$", "[team"), "", "not valid TOML"),
}


@pytest.mark.parametrize("case", sorted(BAD_MISSIONS))
def test_bad_mission_gives_one_line_naming_file_and_field(case: str, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    make, field, problem = BAD_MISSIONS[case]
    path = make(tmp_path)
    assert cli.main(["--mission", str(path), "--hil-base-port", "20700"]) == cli.EXIT_USAGE
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"simlink: {path}")
    assert field in lines[0] and problem in lines[0]
    assert out == ""


def test_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["--mission", str(tmp_path / "nope.toml")]) == cli.EXIT_USAGE
    assert capsys.readouterr().err.strip() == f"simlink: {tmp_path / 'nope.toml'}: no such file"


@pytest.mark.parametrize("argv, message", [
    (["--vehicles", "1,9"], "--vehicles"),
    (["--vehicles", "one"], "--vehicles"),
    (["--duration", "-1"], "--duration"),
    (["--lost-timeout", "0"], "--lost-timeout"),
    (["--monitor", "nohost"], "--monitor"),
    (["--monitor", "127.0.0.1:99999"], "--monitor"),
    (["--hil-base-port", "80"], "--hil-base-port"),
    (["--cpu", "x"], "--cpu"),
    (["--cpu", "4095"], "--cpu 4095"),
])
def test_bad_options_exit_2(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    # a later option wins, so "--hil-base-port 80" replaces the safe default
    assert cli.main(["--mission", str(CASE_STUDY), "--hil-base-port", "20710", *argv]) == cli.EXIT_USAGE
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"simlink: {message}")


def test_port_in_use_exits_3(capsys: pytest.CaptureFixture[str]) -> None:
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", 20723))
    try:
        assert cli.main(["--mission", str(CASE_STUDY), "--hil-base-port", "20720"]) == cli.EXIT_STARTUP
    finally:
        blocker.close()
    err = capsys.readouterr().err.strip()
    assert err.startswith("simlink: cannot open HIL port 127.0.0.1:20723") and "\n" not in err


def test_silent_agents_time_out_with_their_ports(capsys: pytest.CaptureFixture[str]) -> None:
    rc = cli.main(["--mission", str(CASE_STUDY), "--hil-base-port", "20730", "--vehicles", "2,4",
                   "--start-timeout", "0.3"])
    assert rc == cli.EXIT_STARTUP
    err = capsys.readouterr().err.strip()
    assert "no agent said hello within 0.3 s" in err and "2 (port 20732)" in err and "4 (port 20734)" in err


def test_console_script_exit_code_and_no_traceback(tmp_path: Path) -> None:
    path = _edit(tmp_path, r"^mass_kg = .*$", "mass_kg = -0.74")
    p = subprocess.run([sys.executable, "-m", "simlink.cli", "--mission", str(path)], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    assert p.stderr.strip() == f"simlink: {path}: vehicle.mass_kg: must be > 0, got -0.74"


def test_hover_meter_measures_ground_truth_distance() -> None:
    from simlink.world import World

    m = load_mission(CASE_STUDY)
    w = World(m, (1, 2))
    meter = cli._HoverMeter(w, m, altitude_m=4.0, from_s=0.0)
    for v in (1, 2):
        p0 = m.team.member(v).initial_position_m
        w.set_initial_state(v, [p0[0] + 0.03, p0[1], -4.0 + 0.04], hover=True)
    meter.record()
    mx, rms = meter.summary()
    assert mx == pytest.approx(0.05) and rms == pytest.approx(0.05)
    assert np.isfinite(mx)
