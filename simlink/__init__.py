"""Software-in-the-loop stand-in for the flight hardware: dynamics, sensors, HIL MAVLink endpoint, lockstep."""
