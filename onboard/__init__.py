"""On-board agent: flight-hardware link, MAVLink server, phases, flatness, INDI, observer, zenoh."""
