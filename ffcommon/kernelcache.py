"""Where numba keeps formflight's compiled kernels, keyed so that a stale kernel is never loaded.

numba's ``cache=True`` checks only the file that defines a kernel: a kernel
that calls a helper from another module, or reads a constant from one, keeps
its old machine code after that other module changed. Here the cache folder
is named after a hash of every source file of the packages that hold kernels
(``ffcommon``, ``onboard``, ``simlink``), the numba version and the CPU
model, so any change to those sources, an upgrade of numba or a move to
another CPU starts from an empty folder::

    <base>/numba-<version>-<cpu>-<source hash>/

The base folder is ``$FORMFLIGHT_KERNEL_CACHE``, else ``$NUMBA_CACHE_DIR``,
else ``$XDG_CACHE_HOME/formflight/kernels`` (``~/.cache/formflight/kernels``).
:func:`configure` runs when ``ffcommon``, ``onboard`` or ``simlink`` is
imported, before any kernel module imports numba. It sets ``NUMBA_CACHE_DIR``
to the keyed folder and ``FORMFLIGHT_KERNEL_CACHE`` to the base, so child
processes (the agents and the simulator ``gcs run`` starts) compute the same
folder rather than nesting one in another.
"""

from __future__ import annotations

import hashlib
import os
import platform
import re
import shutil
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

KERNEL_PACKAGES = ("ffcommon", "onboard", "simlink")
"""Packages whose sources key the cache: kernels live in them and call only into them."""
BASE_ENV = "FORMFLIGHT_KERNEL_CACHE"
"""Environment variable naming the base folder (and passing it on to child processes)."""
KEEP_FOLDERS = 4
"""Keyed folders kept in the base folder; older ones (unused for a day) are removed."""
STALE_AFTER_S = 86400.0
"""A keyed folder unused this long (s) may be removed once :data:`KEEP_FOLDERS` newer ones exist."""
FOLDER_PREFIX = "numba-"


def source_hash(root: Path) -> str:
    """SHA-256 (hex, first 16 digits) over the ``.py`` files of :data:`KERNEL_PACKAGES` under ``root``.

    Parameters
    ----------
    root
        The folder that holds the packages (the project's or site-packages).

    Returns
    -------
    str
        16 hex digits; they change when any of those files changes, is added or removed.
    """
    digest = hashlib.sha256()
    for package in KERNEL_PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            digest.update(path.relative_to(root).as_posix().encode())
            digest.update(b"\0")
            digest.update(path.read_bytes())
            digest.update(b"\0")
    return digest.hexdigest()[:16]


def cpu_model() -> str:
    """The CPU model as a short folder-safe name (``/proc/cpuinfo``'s model name, else the machine type)."""
    name = ""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("model name") or line.startswith("Model"):
                    name = line.split(":", 1)[1]
                    break
    except OSError:
        pass
    name = name or platform.processor() or platform.machine() or "cpu"
    return re.sub(r"[^A-Za-z0-9]+", "-", name).strip("-").lower()[:40]


def base_folder() -> Path:
    """The base folder of the kernel cache (see the module docstring)."""
    for var in (BASE_ENV, "NUMBA_CACHE_DIR"):
        value = os.environ.get(var)
        if value:
            return Path(value)
    xdg = os.environ.get("XDG_CACHE_HOME")
    try:
        cache = Path(xdg) if xdg else Path.home() / ".cache"
    except RuntimeError:  # no home folder to be found
        cache = Path(tempfile.gettempdir())
    return cache / "formflight" / "kernels"


def folder_key(root: Path) -> str:
    """``numba-<numba version>-<cpu model>-<source hash>`` for the sources under ``root``."""
    try:
        numba_version = metadata.version("numba")
    except metadata.PackageNotFoundError:
        numba_version = "none"
    return f"{FOLDER_PREFIX}{numba_version}-{cpu_model()}-{source_hash(root)}"


def keyed_folder(base: Path, root: Path) -> Path:
    """``base / folder_key(root)``."""
    return base / folder_key(root)


def _prune(base: Path, keep: Path) -> None:
    """Remove keyed folders beyond the :data:`KEEP_FOLDERS` most recently used that are a day old."""
    try:
        folders = sorted((p for p in base.iterdir() if p.is_dir() and p.name.startswith(FOLDER_PREFIX)),
                         key=lambda p: p.stat().st_mtime, reverse=True)
    except OSError:
        return
    now = time.time()
    for old in folders[KEEP_FOLDERS:]:
        try:
            if old != keep and now - old.stat().st_mtime > STALE_AFTER_S:
                shutil.rmtree(old, ignore_errors=True)
        except OSError:
            pass


def configure() -> Path | None:
    """Point numba's cache at the keyed folder of the installed sources; idempotent.

    Returns
    -------
    Path or None
        The folder numba caches kernels in from now on (created; a temporary
        folder when the base cannot be written; None when neither can, and the
        environment is left as it was).
    """
    root = Path(__file__).resolve().parents[1]
    key = folder_key(root)
    base = base_folder()
    folder = base / key
    if os.environ.get("NUMBA_CACHE_DIR") == str(folder):
        return folder
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        base = Path(tempfile.gettempdir()) / f"formflight-kernels-{os.getuid() if hasattr(os, 'getuid') else 0}"
        folder = base / key
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:  # nowhere to write: numba compiles in memory, each process anew
            return None
    try:
        os.utime(folder)  # marks it used, for the pruning of old folders
    except OSError:  # a shared cache folder of another owner: used as it is
        pass
    _prune(base, folder)
    os.environ[BASE_ENV] = str(base)
    os.environ["NUMBA_CACHE_DIR"] = str(folder)
    numba_config = sys.modules.get("numba.core.config")
    if numba_config is not None:  # numba was imported first: its next compile re-reads the environment
        numba_config.reload_config()
    return folder
