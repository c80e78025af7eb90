"""Haptics service: the rehabilitation robot, haptic parameters and variables, assistance."""
