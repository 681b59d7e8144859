"""Quadricycle comfort gateway: CAN I/O, estimation, preview, safety and the daemon loop."""
