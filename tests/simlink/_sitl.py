"""Helpers of the process-level simulator tests: temp missions, subprocesses that never outlive a test."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CASE_STUDY = ROOT / "missions" / "case_study.toml"


def mission_with_port(tmp_path: Path, base_port: int, replacements: dict[str, str] | None = None) -> Path:
    """case_study.toml with ``hil_base_port`` set to ``base_port`` (and other literal line replacements)."""
    text = CASE_STUDY.read_text(encoding="utf-8")
    old = "hil_base_port = 14600"
    assert old in text, "case_study.toml changed: update the test helper"
    text = text.replace(old, f"hil_base_port = {base_port}")
    for a, b in (replacements or {}).items():
        assert a in text, f"{a!r} not in case_study.toml"
        text = text.replace(a, b)
    path = tmp_path / "mission.toml"
    path.write_text(text, encoding="utf-8")
    return path


def simlink_argv(*args: str) -> list[str]:
    """Command line of the simulator process."""
    return [sys.executable, "-m", "simlink.cli", *args]


def responder_argv(mission: Path, vehicle: int, *args: str) -> list[str]:
    """Command line of one hover-responder process."""
    return [sys.executable, "-m", "simlink.hover_responder", "--mission", str(mission), "--vehicle", str(vehicle),
            "--idle-exit", "3", *args]


class Processes:
    """Started processes, all terminated and reaped on :meth:`close` (use as a context manager)."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self, argv: list[str], own_group: bool = False) -> subprocess.Popen:
        """Start ``argv`` (in its own process group and session if ``own_group``, as a shell job is)."""
        p = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=own_group)
        self.procs.append(p)
        return p

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.communicate(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.communicate()

    def __enter__(self) -> Processes:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def finish(p: subprocess.Popen, timeout_s: float) -> tuple[int, str, str]:
    """Wait for ``p``; returns (exit code, stdout, stderr)."""
    out, err = p.communicate(timeout=timeout_s)
    return p.returncode, out, err


def read_json(path: Path) -> dict:
    """A JSON file."""
    return json.loads(path.read_text(encoding="utf-8"))
