"""A seeded mutation fuzzer for mission files, and a worker that runs the mutants through ``gcs plan``.

Mutants start from the shipped missions (``missions/*.toml`` and
``tests/missions/*.toml``), parsed with :mod:`tomllib`, mutated as data
(tables and keys deleted, values of the wrong type, huge / tiny / negative /
NaN / infinite numbers, arrays of the wrong length, duplicated array
elements and so duplicate ids, ports and names, unicode and very long
strings, unknown keys, tables replaced by scalars) and written back as TOML;
a few are mutated as text instead (truncated, a byte flipped, a line
repeated, invalid UTF-8). Mutant ``i`` of seed ``s`` depends on ``(s, i)``
only, so any subset can be regenerated.

Run as a program, the worker plans every mutant with the real ``gcs plan``
command in-process (click's runner) and prints one JSON object: counts of
accepted and refused mutants, refusals by the field they named, every
traceback or malformed error, and the process's peak RSS::

    python -m tests.security.mission_fuzz --count 1000 --seed 1 --plan-budget 1000
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import random
import re
import resource
import sys
import tempfile
import time
import tomllib
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
LONG_STRING_CHARS = 100_000
"""Length of the 'very long string' mutation."""
TEXT_MUTATION_SHARE = 0.1
"""Fraction of mutants that are mutated as text rather than as parsed TOML."""
TIME_KEY_SHARE = 0.4
"""Fraction of value mutations aimed at a duration, time, interval or sample-count field (the fields that size
the planner's work)."""
_TIME_KEY = re.compile(r"(_s$|interval|order|samples|time)")
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def seed_missions() -> list[Path]:
    """The shipped missions the mutants start from, in a fixed order."""
    return sorted((ROOT / "missions").glob("*.toml")) + sorted((ROOT / "tests" / "missions").glob("*.toml"))


# ----------------------------------------------------------------------------------------------------------
# TOML writer (enough for what tomllib parses: tables, arrays of tables, inline values)
# ----------------------------------------------------------------------------------------------------------
def _key(k: str) -> str:
    return k if _BARE_KEY.match(k) else json.dumps(k, ensure_ascii=False)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def to_toml(doc: dict[str, Any]) -> str:
    """``doc`` as TOML text that :func:`tomllib.loads` reads back equal (NaN aside)."""
    out: list[str] = []

    def table(d: dict[str, Any], prefix: str) -> None:
        for k, v in d.items():
            if not isinstance(v, dict) and not _is_table_array(v):
                out.append(f"{_key(k)} = {_value(v)}")
        for k, v in d.items():
            name = f"{prefix}.{_key(k)}" if prefix else _key(k)
            if isinstance(v, dict):
                out.append(f"\n[{name}]")
                table(v, name)
            elif _is_table_array(v):
                for item in v:
                    out.append(f"\n[[{name}]]")
                    table(item, name)

    table(doc, "")
    return "\n".join(out) + "\n"


# ----------------------------------------------------------------------------------------------------------
# mutations
# ----------------------------------------------------------------------------------------------------------
def _paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (keys and list indices) below ``node``."""
    found: list[tuple] = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        p = prefix + (k,)
        found.append(p)
        found.extend(_paths(v, p))
    return found


def _get(doc: Any, path: tuple) -> Any:
    for k in path:
        doc = doc[k]
    return doc


def _nasty_number(rng: random.Random, v: float | int) -> Any:
    pool: list[Any] = [0, -0.0, -1, 1e9, 1e12, 1e308, -1e308, 5e-324, 1e-12, math.nan, math.inf, -math.inf,
                       2 ** 31, 2 ** 63 - 1, -(2 ** 63), 10 ** 400, 7]
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        pool += [v * 1e6, -v, v * 1e-9, v + 1, v * 2, type(v)(0)]
    return rng.choice(pool)


def _nasty_any(rng: random.Random, v: Any) -> Any:
    pool: list[Any] = ["", "x" * LONG_STRING_CHARS, "ümlaut 🚁 \u202eright-to-left \u0000nul", True, [], {},
                       [[]], "1.0", [1.0, "a"], {"unexpected": 1}]
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        pool.append(str(v))
    return rng.choice(pool)


def _pick(rng: random.Random, doc: dict[str, Any], want: Any = None) -> tuple | None:
    paths = [p for p in _paths(doc) if want is None or want(p, _get(doc, p))]
    if not paths:
        return None
    if rng.random() < TIME_KEY_SHARE:
        timed = [p for p in paths if isinstance(p[-1], str) and _TIME_KEY.search(p[-1])]
        if timed:
            return rng.choice(timed)
    return rng.choice(paths)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _mutate_doc(rng: random.Random, doc: dict[str, Any]) -> str:
    """Apply one mutation to ``doc`` in place; its description."""
    op = rng.choice(("number",) * 5 + ("type", "delete", "delete", "length", "duplicate", "unknown",
                                       "table_to_scalar", "swap"))
    if op == "number":
        p = _pick(rng, doc, lambda _p, v: _is_number(v))
        if p is not None:
            old = _get(doc, p[:-1])
            old[p[-1]] = _nasty_number(rng, old[p[-1]])
            return f"number {'.'.join(map(str, p))} = {str(old[p[-1]])[:20]}"
    if op == "type":
        p = _pick(rng, doc)
        if p is not None:
            parent = _get(doc, p[:-1])
            parent[p[-1]] = _nasty_any(rng, parent[p[-1]])
            return f"type {'.'.join(map(str, p))} = {type(parent[p[-1]]).__name__}"
    if op == "delete":
        p = _pick(rng, doc)
        if p is not None:
            del _get(doc, p[:-1])[p[-1]]
            return f"delete {'.'.join(map(str, p))}"
    if op == "length":
        p = _pick(rng, doc, lambda _p, v: isinstance(v, list) and not _is_table_array(v))
        if p is not None:
            arr = _get(doc, p)
            how = rng.choice(("empty", "shorter", "longer", "nested"))
            if how == "empty":
                arr.clear()
            elif how == "shorter" and arr:
                arr.pop()
            elif how == "longer":
                arr.append(arr[-1] if arr else 1.0)
            else:
                arr[:] = [list(arr)]
            return f"length {how} {'.'.join(map(str, p))}"
    if op == "duplicate":
        p = _pick(rng, doc, lambda _p, v: _is_table_array(v))
        if p is not None:
            arr = _get(doc, p)
            arr.insert(rng.randrange(len(arr) + 1), copy.deepcopy(rng.choice(arr)))
            return f"duplicate an element of {'.'.join(map(str, p))}"
    if op == "unknown":
        p = _pick(rng, doc, lambda _p, v: isinstance(v, dict))
        target = _get(doc, p) if p is not None else doc
        target[rng.choice(("duration_S", "unknown_field", "ßeta"))] = 1.0
        return f"unknown key in {'.'.join(map(str, p or ()))}"
    if op == "table_to_scalar":
        p = _pick(rng, doc, lambda _p, v: isinstance(v, dict) or _is_table_array(v))
        if p is not None:
            _get(doc, p[:-1])[p[-1]] = rng.choice((3, "table", [1, 2, 3]))
            return f"scalar for table {'.'.join(map(str, p))}"
    p, q = _pick(rng, doc, lambda _p, v: not isinstance(v, dict)), _pick(rng, doc, lambda _p, v: not isinstance(v, dict))
    if p is not None and q is not None and p[:len(q)] != q and q[:len(p)] != p:
        a, b = _get(doc, p[:-1]), _get(doc, q[:-1])
        a[p[-1]], b[q[-1]] = b[q[-1]], a[p[-1]]
        return f"swap {'.'.join(map(str, p))} and {'.'.join(map(str, q))}"
    return "no-op"


def _mutate_text(rng: random.Random, text: str) -> tuple[bytes, str]:
    data = text.encode("utf-8")
    how = rng.choice(("truncate", "flip", "repeat_line", "bad_utf8", "bom"))
    if how == "truncate":
        return data[:rng.randrange(len(data))], how
    if how == "flip":
        i = rng.randrange(len(data))
        return data[:i] + bytes([rng.randrange(256)]) + data[i + 1:], how
    if how == "repeat_line":
        lines = text.splitlines(keepends=True)
        i = rng.randrange(len(lines))
        return "".join(lines[:i + 1] + [lines[i]] + lines[i + 1:]).encode("utf-8"), how
    if how == "bad_utf8":
        i = rng.randrange(len(data))
        return data[:i] + b"\xff\xfe\xc3" + data[i:], how
    return b"\xef\xbb\xbf" + data, how


@dataclass(frozen=True)
class Mutant:
    """One mutated mission file."""

    index: int
    """Position in the generated sequence."""
    source: str
    """Name of the shipped mission it started from."""
    operations: tuple[str, ...]
    """What was done to it, in order."""
    data: bytes
    """The file's bytes."""


def mutant(seed: int, index: int, sources: list[Path] | None = None) -> Mutant:
    """Mutant ``index`` of ``seed`` (1 to 3 mutations of one shipped mission)."""
    srcs = sources if sources is not None else seed_missions()
    rng = random.Random(seed * 1_000_003 + index)
    src = rng.choice(srcs)
    text = src.read_text(encoding="utf-8")
    if rng.random() < TEXT_MUTATION_SHARE:
        data, how = _mutate_text(rng, text)
        return Mutant(index, src.name, (f"text {how}",), data)
    doc = tomllib.loads(text)
    # mostly one mutation: a mutant with several is nearly always refused for the first, and the planner behind
    # the loader is only reached by mutants the loader accepts
    ops = tuple(_mutate_doc(rng, doc) for _ in range(rng.choices((1, 2, 3), (6, 3, 1))[0]))
    return Mutant(index, src.name, ops, to_toml(doc).encode("utf-8"))


# ----------------------------------------------------------------------------------------------------------
# running them
# ----------------------------------------------------------------------------------------------------------
@dataclass
class FuzzReport:
    """What a fuzz run found."""

    mutants: int = 0
    """Mutants run."""
    accepted: int = 0
    """Mutants that planned (exit 0)."""
    refused: dict[str, int] = field(default_factory=dict)
    """Refused mutants (exit 2, one ``error:`` line) by what the error named (its first field component)."""
    validated_only: int = 0
    """Mutants the mission loader accepted that were not planned (over the plan budget)."""
    bad: list[dict[str, Any]] = field(default_factory=list)
    """Tracebacks, uncaught exceptions, other exit codes or malformed error output: must stay empty."""
    peak_rss_mb: float = 0.0
    """Peak resident set size of the process (MB)."""
    wall_s: float = 0.0
    """Wall time of the run (s)."""


_ERROR_LINE = re.compile(r"^gcs: error: (.*)$", re.M)


def classify_error(message: str, path: str) -> str:
    """The refusal's category: the top-level table the error names, or what kind of failure it was."""
    rest = message[len(path) + 2:] if message.startswith(path + ": ") else message
    head = rest.split(":", 1)[0].strip()
    if rest.startswith(("not valid TOML", "cannot read")):
        return "toml"
    if re.fullmatch(r"[A-Za-z_][\w\[\]]*(\.[\w\[\]]+)*", head):
        return re.sub(r"\[\d+\]", "", head.split(".")[0])
    return "planner"


MAX_ERROR_CHARS = 1000
"""Longest acceptable ``gcs: error:`` line."""
_WARNING = re.compile(r"^\S+:\d+: \w*Warning: ")


def check_output(exit_code: int, output: str, exception: BaseException | None) -> str:
    """Empty when a ``gcs plan`` outcome is acceptable, else what is wrong with it.

    Acceptable: exit 0, or exit 2 with exactly one ``gcs: error:`` line of at most :data:`MAX_ERROR_CHARS`
    characters; every line is the CLI's own (``gcs``-prefixed) or a Python warning and its source line.
    """
    if exception is not None and not isinstance(exception, SystemExit):
        return f"uncaught {type(exception).__name__}: {exception}"
    if "Traceback" in output:
        return "traceback in the output"
    lines = output.splitlines()
    for k, line in enumerate(lines):
        if not (line.startswith("gcs") or _WARNING.match(line) or (k > 0 and _WARNING.match(lines[k - 1]))
                or not line.strip()):
            return f"stray output line {line[:200]!r}"
    if exit_code == 0:
        return ""
    if exit_code != 2:
        return f"exit code {exit_code}"
    errors = _ERROR_LINE.findall(output)
    if len(errors) != 1:
        return f"{len(errors)} 'gcs: error:' lines"
    if len(errors[0]) > MAX_ERROR_CHARS:
        return f"error line of {len(errors[0])} characters"
    return ""


def run_mutants(seed: int, count: int, plan_budget: int, workdir: Path) -> FuzzReport:
    """Run mutants ``0..count-1`` of ``seed`` through ``gcs plan`` in this process.

    A mutant the loader refuses goes through the CLI as well (it stops at validation). Of the mutants the loader
    accepts, the first ``plan_budget`` are planned (fast mode); the rest are counted as validated only.
    """
    from click.testing import CliRunner

    from ffcommon.errors import FormflightError
    from ffcommon.mission import load_mission
    from groundstation.cli import main

    report = FuzzReport()
    started = time.monotonic()
    sources = seed_missions()
    runner = CliRunner()
    for i in range(count):
        m = mutant(seed, i, sources)
        path = workdir / f"mutant_{i:05d}.toml"
        path.write_bytes(m.data)
        report.mutants += 1
        try:
            load_mission(path)
            loads = True
        except FormflightError:
            loads = False
        except Exception as exc:  # noqa: BLE001 — a crash of the loader is what the fuzz looks for
            report.bad.append({"index": i, "source": m.source, "operations": list(m.operations),
                               "problem": f"load_mission raised {type(exc).__name__}: {exc}"[:500]})
            continue
        if loads and report.accepted >= plan_budget:
            report.validated_only += 1
            continue
        result = runner.invoke(main, ["plan", str(path), "--mode", "fast", "--out", str(workdir / f"plan_{i}")])
        problem = check_output(result.exit_code, result.output, result.exception)
        if problem and result.exc_info is not None and result.exc_info[2] is not None:
            frame = traceback.extract_tb(result.exc_info[2])[-1]
            problem += f" (at {Path(frame.filename).name}:{frame.lineno})"
        if problem:
            report.bad.append({"index": i, "source": m.source, "operations": list(m.operations),
                               "problem": problem[:500], "output": result.output[-800:]})
        elif result.exit_code == 0:
            report.accepted += 1
        else:
            why = classify_error(_ERROR_LINE.findall(result.output)[0], str(path))
            report.refused[why] = report.refused.get(why, 0) + 1
    report.wall_s = time.monotonic() - started
    report.peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return report


def main(argv: list[str] | None = None) -> int:
    """Run a fuzz and print its :class:`FuzzReport` as JSON; exit 1 if any mutant misbehaved."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--count", type=int, default=300)
    ap.add_argument("--plan-budget", type=int, default=10, help="Most mutants planned (the rest only validated).")
    ap.add_argument("--memory-limit-mb", type=int, default=0,
                    help="Cap this process's data segment (RLIMIT_DATA) so a runaway allocation fails fast.")
    args = ap.parse_args(argv)
    if args.memory_limit_mb:
        limit = args.memory_limit_mb * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_DATA, (limit, limit))
    with tempfile.TemporaryDirectory(prefix="mission_fuzz_") as tmp:
        report = run_mutants(args.seed, args.count, args.plan_budget, Path(tmp))
    print(json.dumps(report.__dict__, indent=1, sort_keys=True))
    return 1 if report.bad else 0


if __name__ == "__main__":
    sys.exit(main())
