"""Start and stop the processes of a SITL run (``simlink`` and the agents).

Every child runs in its own session (process group) and, on Linux, is told
to die with the GCS (``PR_SET_PDEATHSIG``), so neither Ctrl-C nor a crash of
the GCS leaves orphans. :meth:`ProcessSupervisor.check` reports a child
that died unexpectedly so the run can stop everything.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Sequence

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except OSError:
        pass


@dataclass
class Child:
    """One supervised process."""

    name: str
    """Short name ("simlink", "agent-3")."""
    argv: list[str]
    """Command line."""
    process: subprocess.Popen[bytes]
    """The running process."""
    log_path: Path | None
    """Where its stdout/stderr go."""
    log_file: IO[bytes] | None = field(default=None, repr=False)


class ChildDied(RuntimeError):
    """A supervised process exited while the run still needed it."""

    def __init__(self, name: str, returncode: int, log_path: Path | None, tail: str) -> None:
        self.name = name
        self.returncode = returncode
        self.log_path = log_path
        self.tail = tail
        where = f" (log: {log_path})" if log_path else ""
        super().__init__(f"{name} exited with code {returncode}{where}" + (f"\n{tail}" if tail else ""))


class ProcessSupervisor:
    """Owns the child processes of a run; use as a context manager."""

    def __init__(self, log_dir: Path | None = None) -> None:
        self.log_dir = log_dir
        self.children: list[Child] = []

    def start(self, name: str, argv: Sequence[str], env: dict[str, str] | None = None) -> Child:
        """Start ``argv`` as child ``name``; its output goes to ``<log_dir>/<name>.log``."""
        log_path = None
        out: IO[bytes] | int = subprocess.DEVNULL
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            log_path = self.log_dir / f"{name}.log"
            out = open(log_path, "wb")
        full_env = dict(os.environ)
        full_env.update(env or {})
        full_env.setdefault("PYTHONUNBUFFERED", "1")
        proc = subprocess.Popen(list(argv), stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=full_env, start_new_session=True, preexec_fn=_die_with_parent)
        child = Child(name, list(argv), proc, log_path, out if not isinstance(out, int) else None)
        self.children.append(child)
        return child

    def check(self, allowed_to_exit: Sequence[str] = ()) -> None:
        """Raise :class:`ChildDied` if a child that must keep running has exited."""
        for c in self.children:
            rc = c.process.poll()
            if rc is not None and c.name not in allowed_to_exit:
                raise ChildDied(c.name, rc, c.log_path, self.tail(c))

    def wait(self, name: str, timeout_s: float) -> int | None:
        """Wait for child ``name`` to exit; its return code, or None on time-out."""
        for c in self.children:
            if c.name == name:
                try:
                    return c.process.wait(timeout=timeout_s)
                except subprocess.TimeoutExpired:
                    return None
        raise KeyError(name)

    @staticmethod
    def tail(child: Child, lines: int = 8) -> str:
        """The last lines of a child's log."""
        if child.log_path is None or not child.log_path.exists():
            return ""
        if child.log_file is not None:
            child.log_file.flush()
        text = child.log_path.read_text(errors="replace").splitlines()
        return "\n".join(text[-lines:])

    def stop_all(self, grace_s: float = 3.0) -> None:
        """SIGTERM every child's process group, then SIGKILL what is left."""
        for c in self.children:
            if c.process.poll() is None:
                try:
                    os.killpg(c.process.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace_s
        for c in self.children:
            remaining = max(deadline - time.monotonic(), 0.01)
            try:
                c.process.wait(timeout=remaining)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(c.process.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                c.process.wait()
        for c in self.children:
            if c.log_file is not None and not c.log_file.closed:
                c.log_file.close()

    def __enter__(self) -> "ProcessSupervisor":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop_all()


def python_module_argv(module: str, *args: str) -> list[str]:
    """argv that runs ``python -m module args`` with this interpreter."""
    return [sys.executable, "-m", module, *args]
