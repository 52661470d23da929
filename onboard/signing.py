"""MAVLink 2 signing on the agent's GCS link.

The agent signs everything it sends to the GCS and admits only frames that
carry a valid signature with a fresh timestamp, using vehicle ``i``'s key from
the mission keystore (``<keystore>/mavlink/vehicle_<i>.key``, written by
``gcs keys``; layout in ``docs/gcs-link.md``). The checks themselves are in
:class:`ffcommon.mavsign.SignatureVerifier`, shared with the GCS end: it
counts unsigned, wrong-key/forged, replayed and reflected frames and changes
its state only on valid ones, so a forger can neither replay nor push the
stream timestamps ahead of the legitimate GCS. The signing clock starts at the
wall clock and, with every stream's last timestamp, is kept next to the key
(``vehicle_<i>.timestamps``), so a capture replayed after a restart is stale.
Frames that claim the vehicle's own system id (its own frames, reflected) are
refused.
"""

from __future__ import annotations

from ffcommon.mavsign import LinkSigning, SigningStateFile, read_signing_key, signing_key_path, signing_state_path
from ffcommon.mission import Mission

AGENT_LINK_ID = 0
"""Link id the agent puts in its signatures (one link: toward the GCS)."""


def agent_link_signing(mission: Mission, vehicle_id: int, *, enabled: bool | None = None) -> LinkSigning:
    """The signing state of vehicle ``vehicle_id``'s GCS link.

    Parameters
    ----------
    mission
        The mission; ``mission.security`` says whether the link is signed and where keys are.
    vehicle_id
        This vehicle's system id.
    enabled
        Override ``mission.security.signing`` (None keeps the mission's choice).

    Raises
    ------
    ffcommon.errors.KeyFileError
        Signing is on and the key is missing, too open or malformed, or its timestamp file is unreadable.
    """
    signed = mission.security.signing if enabled is None else enabled
    if not signed:
        return LinkSigning(None)
    store = mission.security.keystore
    key = read_signing_key(signing_key_path(store, vehicle_id))
    return LinkSigning(key, AGENT_LINK_ID, own_system_id=vehicle_id,
                       state_file=SigningStateFile(signing_state_path(store, vehicle_id)))
