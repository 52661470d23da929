"""Ground station: mission planning (MIQP minimum snap), MAVLink client, ``gcs`` CLI, reports."""
