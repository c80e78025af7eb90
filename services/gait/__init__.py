"""Gait station: the simulated Lokomat and its walker (the service shell is not built yet)."""
