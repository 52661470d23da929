"""The process supervisor leaves no orphans and reports dead children."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest

from groundstation.supervisor import ChildDied, ProcessSupervisor


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_stop_all_kills_children_and_grandchildren(tmp_path: Path) -> None:
    script = ("import subprocess, sys, time\n"
              "p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])\n"
              "print(p.pid, flush=True)\n"
              "time.sleep(60)\n")
    with ProcessSupervisor(tmp_path) as sup:
        child = sup.start("parent", [sys.executable, "-c", script])
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not (tmp_path / "parent.log").read_text().strip():
            time.sleep(0.05)
        grandchild = int((tmp_path / "parent.log").read_text().split()[0])
        assert _alive(grandchild)
    assert child.process.poll() is not None
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and _alive(grandchild):
        time.sleep(0.05)
    assert not _alive(grandchild)


def test_check_reports_dead_child_with_log_tail(tmp_path: Path) -> None:
    with ProcessSupervisor(tmp_path) as sup:
        sup.start("crasher", [sys.executable, "-c", "print('boom happened'); raise SystemExit(3)"])
        sup.wait("crasher", 10)
        with pytest.raises(ChildDied) as err:
            sup.check()
        assert err.value.returncode == 3 and "boom happened" in err.value.tail
        sup.check(allowed_to_exit=("crasher",))
