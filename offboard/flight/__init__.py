"""The flight: the loop that owns time, the mission, the outputs, the set-up with the autopilot,
logs, and the same loop over MAVSDK (real time and child processes: ``offboard.process``)."""
