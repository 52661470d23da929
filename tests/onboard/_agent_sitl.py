"""Helpers of the agent SITL tests: temp missions with own ports and keys."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def mission_copy(tmp_path: Path, source: str | Path, base: int, extra: dict[str, str] | None = None) -> Path:
    """``missions/<source>`` (or the mission file ``source`` given as a path) with ports BASE+{0,100,200}+id and a
    keystore inside ``tmp_path``."""
    source_path = source if isinstance(source, Path) else ROOT / "missions" / source
    text = source_path.read_text(encoding="utf-8")
    head = f"[team]\nhil_base_port = {base}\ngcs_base_port = {base + 100}\nzenoh_base_port = {base + 200}\n"
    for line in ("hil_base_port", "gcs_base_port", "zenoh_base_port"):
        text = "\n".join(x for x in text.splitlines() if not x.startswith(line)) + "\n"
    text = text.replace("[team]\n", head, 1)
    lines = [x for x in text.splitlines() if not x.startswith("keystore")]
    text = "\n".join(lines).replace("[security]\n", f"[security]\nkeystore = \"{tmp_path / 'keys'}\"\n", 1) + "\n"
    for a, b in (extra or {}).items():
        assert a in text, a
        text = text.replace(a, b)
    path = tmp_path / source_path.name
    path.write_text(text, encoding="utf-8")
    return path
