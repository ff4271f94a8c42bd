"""The lab: the controllers compared, the scenarios, tuning, faults, the lossy relay, plots and
the SITL harness."""
