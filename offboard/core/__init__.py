"""The pure core: geometry, parameter sets, types, trajectories, allocation, figures (no I/O)."""
