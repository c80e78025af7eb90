"""Robot devices: one protocol (``base.HapticDevice``), simulated and replayed robots."""
