"""The MAVLink edge: link URLs, the sans-I/O codec and telemetry, the transport, flight modes,
signing keys, PX4's events, where the SITL firmware is."""
