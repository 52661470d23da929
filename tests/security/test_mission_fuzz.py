"""``gcs plan`` on hostile mission files: one error line or a plan, never a traceback, bounded memory.

The mutants come from :mod:`tests.security.mission_fuzz` (seeded). The fuzz
runs in a worker process so its peak RSS is its own.
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from click.testing import CliRunner

from ffcommon.errors import FormflightError
from ffcommon.mission import Waypoint, load_mission
from groundstation.cli import main
from groundstation.planner.fast import GUIDE_SAMPLES_PER_READ, SAMPLES_PER_PIECE, guide_samples
from groundstation.planner.mission import mission_problem
from tests.security.mission_fuzz import ROOT, check_output, mutant, seed_missions, to_toml

FUZZ_MUTANTS = 300
PLANNED_MUTANTS = 12
"""Mutants the loader accepts that the CI fuzz also plans (about 0.6 s each); the rest are only validated."""
PEAK_RSS_LIMIT_MB = 1500.0
"""Bound on the peak resident memory of a fuzz run or one ``gcs plan`` process."""
CASE_STUDY = ROOT / "missions" / "case_study.toml"


def _variant(tmp_path: Path, old: str, new: str) -> Path:
    text = CASE_STUDY.read_text(encoding="utf-8")
    assert old in text, old
    path = tmp_path / "variant.toml"
    path.write_text(text.replace(old, new, 1), encoding="utf-8")
    return path


@pytest.mark.parametrize(("old", "new", "expected"), [
    ("duration_s = 5.0 ", "duration_s = 1e9 ", "formation_phase.duration_s: must be ≤ 3600.0, got 1000000000.0"),
    ("time_s = 24.0", "time_s = 1e12", "mission_phase.waypoint[2].time_s: must be ≤ 3600.0"),
    ('name = "case_study"', f'name = "{"x" * 40}"', "mission.name: at most 32 bytes"),
    ('name = "wall_west"', f'name = "{"w" * 100_000}"', "obstacles[0].name: 1..64 printable characters, got 'www"),
    ("mass_kg = 0.74", 'mass_kg = "' + "9" * 100_000 + '"', "vehicle.mass_kg: expected a number, got str '999"),
    ("[mission]", "[mission_]", "mission: missing required table"),
    ("rotor_speed_max_rad_s = 825.0", "rotor_speed_max_rad_s = 1e308", "magnitude must be ≤ 1e+09"),
    ("intervals = 1", "intervals = 50", "the formation phase's collision constraints have 45.9 million coefficients, more than the planner's 25 million"),
], ids=["formation_1e9_s", "waypoint_1e12_s", "long_mission_name", "long_obstacle_name",
        "long_string_for_number", "mission_table_missing", "rotor_speed_1e308", "formation_50_intervals"])
def test_known_bad_fields_give_one_short_error_line(tmp_path: Path, old: str, new: str, expected: str) -> None:
    path = _variant(tmp_path, old, new)
    result = CliRunner().invoke(main, ["plan", str(path), "--out", str(tmp_path / "plan")])
    assert check_output(result.exit_code, result.output, result.exception) == ""
    assert result.exit_code == 2 and expected in result.output, result.output


def test_a_mission_without_its_phase_tables_is_refused_naming_them(tmp_path: Path) -> None:
    text = CASE_STUDY.read_text(encoding="utf-8")
    start, end = text.index("[formation_phase]"), text.index("[mission_phase]")
    path = tmp_path / "no_formation.toml"
    path.write_text(text[:start] + text[end:], encoding="utf-8")
    result = CliRunner().invoke(main, ["plan", str(path), "--out", str(tmp_path / "plan")])
    assert check_output(result.exit_code, result.output, result.exception) == "" and result.exit_code == 2
    assert f"{path}: formation_phase: missing table: --phase all plans the formation phase from it" in result.output
    roulette = CliRunner().invoke(main, ["plan", str(ROOT / "missions" / "roulette.toml"), "--phase", "mission",
                                         "--out", str(tmp_path / "plan2")])
    assert roulette.exit_code == 2 and "mission_phase: missing table: --phase mission" in roulette.output


def test_guide_sampling_is_sized_by_the_pieces_not_by_the_phase_length() -> None:
    mission = load_mission(CASE_STUDY)
    mp = mission.mission_phase
    assert mp is not None
    assert guide_samples(mission_problem(mission)) == 1200  # 24 s at 50 Hz, as before: the plan is unchanged
    stretched = tuple(Waypoint(w.time_s * 2e6 / 24.0, w.position_m, w.yaw_rad) for w in mp.waypoints)
    long = mission_problem(replace(mission, mission_phase=replace(mp, waypoints=stretched)))
    reads = long.n_segments * long.pieces_per_segment * SAMPLES_PER_PIECE
    assert guide_samples(long) == GUIDE_SAMPLES_PER_READ * reads < 4000  # was 10⁸ (3.2 GB) at 2·10⁶ s


def test_the_mutation_generator_is_seeded_and_writes_toml_back() -> None:
    import tomllib

    for path in seed_missions():
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
        assert tomllib.loads(to_toml(doc)) == doc, path
    assert [mutant(1, i).data for i in range(20)] == [mutant(1, i).data for i in range(20)]
    assert mutant(1, 3).data != mutant(2, 3).data
    assert len({m.source for m in (mutant(1, i) for i in range(60))}) == len(seed_missions())


@pytest.mark.slow
def test_mission_fuzz_gives_no_traceback_and_bounded_memory() -> None:
    proc = subprocess.run([sys.executable, "-m", "tests.security.mission_fuzz", "--seed", "1",
                           "--count", str(FUZZ_MUTANTS), "--plan-budget", str(PLANNED_MUTANTS)],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    report = json.loads(proc.stdout)
    assert report["bad"] == [], json.dumps(report["bad"], indent=1)[:4000]
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert report["mutants"] == FUZZ_MUTANTS
    assert report["accepted"] == PLANNED_MUTANTS  # some mutants do plan: the planner is reached
    refused = sum(report["refused"].values())
    assert refused + report["accepted"] + report["validated_only"] == FUZZ_MUTANTS
    assert refused > FUZZ_MUTANTS // 2 and len(report["refused"]) >= 10  # refusals from many tables
    assert report["peak_rss_mb"] < PEAK_RSS_LIMIT_MB, report["peak_rss_mb"]


@pytest.mark.slow
def test_mutants_through_the_real_gcs_process(tmp_path: Path) -> None:
    """One mutant of each outcome through ``python -m groundstation.cli plan``: exit code, output, memory."""
    picked: dict[str, int] = {}
    for i in range(200):
        m = mutant(1, i)
        path = tmp_path / f"m{i}.toml"
        path.write_bytes(m.data)
        try:
            load_mission(path)
            kind = "loads"
        except FormflightError as exc:
            kind = "toml" if "not valid TOML" in str(exc) else "invalid"
        picked.setdefault(kind, i)
        if len(picked) == 3:
            break
    assert set(picked) == {"loads", "invalid", "toml"}
    codes = {}
    for kind, i in picked.items():
        proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "plan", str(tmp_path / f"m{i}.toml"),
                               "--mode", "fast", "--out", str(tmp_path / f"plan{i}")],
                              capture_output=True, text=True, timeout=180, cwd=ROOT)
        out = proc.stdout + proc.stderr
        assert check_output(proc.returncode, out, None) == "", (kind, i, out[-2000:])
        codes[kind] = proc.returncode
    assert codes["invalid"] == 2 and codes["toml"] == 2
    assert codes["loads"] in (0, 2)  # a plan, or a planner error line
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    assert peak_mb < PEAK_RSS_LIMIT_MB, peak_mb
