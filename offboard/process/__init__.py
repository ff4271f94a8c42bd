"""What a process of ours needs from the operating system: real-time scheduling (``rt``), the
children it starts and how they end (``children``), the garbage collector off the deadlines
(``quiet_gc``). Below both the controller's flight loop and the bundled vehicle."""
