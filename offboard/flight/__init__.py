"""The flight: the loop that owns time, the mission, the outputs, the set-up with the autopilot,
real-time scheduling, processes, logs, and the same loop over MAVSDK."""
