"""MAVLink signing keys of a mission: generation into the keystore, and loading for the GCS.

One 32-byte key per vehicle, shared by the GCS and that vehicle only, so a
stolen vehicle key opens no other link. Layout (also in ``docs/gcs-link.md``)::

    <keystore>/mavlink/vehicle_<id>.key   64 hex digits + newline, mode 0600; folder mode 0700

Zenoh certificates live in the same keystore but are made by
``ffcommon.credentials`` (not here).
"""

from __future__ import annotations

import secrets
from pathlib import Path

from ffcommon.errors import KeyFileError
from ffcommon.mavsign import read_signing_key, signing_key_path, write_signing_key
from ffcommon.mission import Mission
from groundstation.errors import KeystoreError


def generate_signing_keys(keystore: Path, vehicle_ids: tuple[int, ...] | list[int], *,
                          force: bool = False) -> list[Path]:
    """Write a fresh random key for every vehicle.

    Parameters
    ----------
    keystore
        Keystore folder (created with mode 0700 if missing).
    vehicle_ids
        System ids to make keys for.
    force
        Overwrite existing key files; without it nothing is written if any exists.

    Returns
    -------
    list of Path
        The key files written.

    Raises
    ------
    KeystoreError
        A key file exists and ``force`` is false, or the folder cannot be written.
    """
    paths = [signing_key_path(Path(keystore), vid) for vid in vehicle_ids]
    if not force:
        existing = [p for p in paths if p.exists()]
        if existing:
            raise KeystoreError(existing[0], f"{len(existing)} key file(s) exist already; use --force to replace them")
    try:
        for p in paths:
            write_signing_key(p, secrets.token_bytes(32), force=force)
    except KeyFileError as exc:
        raise KeystoreError(exc.path, exc.problem) from None
    except OSError as exc:
        raise KeystoreError(keystore, f"cannot write keys: {exc.strerror}") from None
    return paths


def mission_signing_keys(mission: Mission, *, force: bool = False) -> list[Path]:
    """:func:`generate_signing_keys` for every vehicle of ``mission`` into ``mission.security.keystore``."""
    return generate_signing_keys(mission.security.keystore, mission.team.ids, force=force)


def gcs_signing_key(mission: Mission, vehicle_id: int) -> bytes | None:
    """The key the GCS uses toward ``vehicle_id`` (None when the mission's links are unsigned).

    Raises
    ------
    KeystoreError
        Signing is on and the key is missing, too open or malformed.
    """
    if not mission.security.signing:
        return None
    try:
        return read_signing_key(signing_key_path(mission.security.keystore, vehicle_id))
    except KeyFileError as exc:
        raise KeystoreError(exc.path, exc.problem) from None
