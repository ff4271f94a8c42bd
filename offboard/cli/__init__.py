"""The `offboard` command: main.py wires one module per command; common.py is what they share."""
