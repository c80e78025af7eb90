"""MCAP recording and replay (see README.md).

The cores, :mod:`~services.recorder.mcap_writer` and :mod:`~services.recorder.repair`,
import neither zenoh nor asyncio (the reader they share with the replay devices and
the datasets is :mod:`common.recording`); the shells are
:mod:`~services.recorder.service` (the ``recorder`` service) and
:mod:`~services.recorder.replay`. Nothing is imported here, so that offline tools can
read recordings without loading the bus.
"""
