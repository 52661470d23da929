"""The kernel cache never serves a kernel compiled against another version of the sources it calls."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from ffcommon import kernelcache

ROOT = Path(__file__).resolve().parents[2]

HELPER = '''
from numba import njit


@njit(cache=True)
def helper_value():
    return {value}
'''
KERNEL = '''
from numba import njit

from {helper_package}.probe_helper import helper_value


@njit(cache=True)
def kernel():
    return helper_value() + 1.0
'''
RUN = ("import sys; from {kernel_package}.probe_kernel import kernel; "
       "print(kernel(), kernel.stats.cache_hits.get(kernel.signatures[0], 0))")


def _tree(tmp: Path, helper_package: str, kernel_package: str) -> Path:
    """A copy of the kernel packages with a probe kernel in one package calling a helper in another."""
    root = tmp / "src"
    for package in kernelcache.KERNEL_PACKAGES:
        shutil.copytree(ROOT / package, root / package, ignore=shutil.ignore_patterns("__pycache__"))
    for package in (helper_package, kernel_package):
        (root / package).mkdir(exist_ok=True)
        (root / package / "__init__.py").touch()
    (root / helper_package / "probe_helper.py").write_text(HELPER.format(value=1.0), encoding="utf-8")
    (root / kernel_package / "probe_kernel.py").write_text(KERNEL.format(helper_package=helper_package),
                                                           encoding="utf-8")
    return root


def _run(root: Path, kernel_package: str, cache: Path) -> tuple[float, int]:
    env = {k: v for k, v in os.environ.items() if k not in (kernelcache.BASE_ENV, "NUMBA_CACHE_DIR")}
    env.update(PYTHONPATH=str(root), NUMBA_CACHE_DIR=str(cache), PYTHONDONTWRITEBYTECODE="1")
    out = subprocess.run([sys.executable, "-c", RUN.format(kernel_package=kernel_package)], cwd=root, env=env,
                         capture_output=True, text=True, timeout=300, check=True).stdout.split()
    return float(out[0]), int(out[1])


def _change_helper(root: Path, package: str, value: float) -> None:
    path = root / package / "probe_helper.py"
    path.write_text(HELPER.format(value=value), encoding="utf-8")
    stat = path.stat()
    os.utime(path, (stat.st_atime + 10, stat.st_mtime + 10))  # a later edit, as an editor makes it


@pytest.mark.slow
def test_a_changed_helper_in_another_module_recompiles_the_kernel_that_calls_it(tmp_path: Path) -> None:
    root = _tree(tmp_path, "ffcommon", "onboard")
    cache = tmp_path / "cache"
    assert _run(root, "onboard", cache) == (2.0, 0)  # compiled
    assert _run(root, "onboard", cache) == (2.0, 1)  # loaded from the cache
    _change_helper(root, "ffcommon", 5.0)
    assert _run(root, "onboard", cache)[0] == 6.0  # recompiled against the new helper, not the cached 2.0
    assert len([p for p in cache.iterdir() if p.name.startswith(kernelcache.FOLDER_PREFIX)]) == 2


@pytest.mark.slow
def test_plain_numba_cache_would_serve_the_stale_kernel(tmp_path: Path) -> None:
    """The premise of the keyed folder: numba alone keys a kernel on its own file only."""
    root = _tree(tmp_path, "plainhelper", "plainkernel")
    cache = tmp_path / "cache"
    assert _run(root, "plainkernel", cache) == (2.0, 0)
    _change_helper(root, "plainhelper", 5.0)
    assert _run(root, "plainkernel", cache) == (2.0, 1)  # stale: numba reused the kernel built on the old helper


def _child_cache_dir(env: dict[str, str]) -> str:
    code = "import ffcommon, os; print(os.environ['NUMBA_CACHE_DIR'])"
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120,
                          check=True, cwd=ROOT).stdout.strip()


def test_child_processes_use_the_same_folder_and_do_not_nest_one_in_another() -> None:
    ours = os.environ["NUMBA_CACHE_DIR"]  # set when this process imported ffcommon
    name = Path(ours).name
    assert name.startswith(f"numba-{__import__('numba').__version__}-{kernelcache.cpu_model()}-")
    assert name.endswith(kernelcache.source_hash(ROOT))
    assert _child_cache_dir(dict(os.environ)) == ours


def test_a_base_folder_that_cannot_be_made_falls_back_to_the_temporary_folder(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder", encoding="utf-8")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env[kernelcache.BASE_ENV] = str(blocker / "kernels")
    got = Path(_child_cache_dir(env))
    assert got.parent.parent == Path(tempfile.gettempdir()) and got.parent.name.startswith("formflight-kernels-")
    assert got.name == Path(os.environ["NUMBA_CACHE_DIR"]).name


def test_source_hash_changes_with_any_source_file(tmp_path: Path) -> None:
    for package in kernelcache.KERNEL_PACKAGES:
        (tmp_path / package).mkdir()
        (tmp_path / package / "__init__.py").write_text("", encoding="utf-8")
    before = kernelcache.source_hash(tmp_path)
    (tmp_path / "simlink" / "constants.py").write_text("G = 9.81\n", encoding="utf-8")
    added = kernelcache.source_hash(tmp_path)
    (tmp_path / "simlink" / "constants.py").write_text("G = 9.80665\n", encoding="utf-8")
    changed = kernelcache.source_hash(tmp_path)
    assert len({before, added, changed}) == 3
