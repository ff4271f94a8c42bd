"""The Zenoh bus (zenoh_bus), its pure protocol and the ROS 2 encoding."""
