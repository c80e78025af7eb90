"""The robot's frame and the channels of ``raw/haptic`` (shared by every haptics module).

Frame (the HapticMaster seen from the patient, table top at ``z = 0``):

- ``x``: horizontal left-right, positive to the patient's right;
- ``y``: horizontal away from the patient (forward);
- ``z``: vertical, positive up. The *load force* is the vertical force ``fz``.

Channels, in this order, SI units: end-effector position (m), velocity (m/s), the
force the hand exerts on the end-effector as measured by the robot's force sensor
(N), and the gripper's grasp force (N, >= 0). The assistance force the robot adds
is not part of ``raw/haptic``; it is on ``haptics/assistance``.
"""

from __future__ import annotations

from typing import Final

__all__ = ["CHANNELS", "FORCE", "GRASP", "IDX", "N_CHANNELS", "POS", "UNITS", "VEL"]

CHANNELS: Final[tuple[str, ...]] = (
    "x", "y", "z", "vx", "vy", "vz", "fx", "fy", "fz", "grasp",
)  # fmt: skip
UNITS: Final[tuple[str, ...]] = ("m", "m", "m", "m/s", "m/s", "m/s", "N", "N", "N", "N")
N_CHANNELS: Final[int] = len(CHANNELS)
IDX: Final[dict[str, int]] = {c: i for i, c in enumerate(CHANNELS)}

#: column slices of a (n_samples, N_CHANNELS) block
POS: Final[slice] = slice(0, 3)
VEL: Final[slice] = slice(3, 6)
FORCE: Final[slice] = slice(6, 9)
GRASP: Final[int] = 9
