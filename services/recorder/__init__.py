"""MCAP recording and replay (see README.md).

The cores, :mod:`~services.recorder.mcap_writer` and
:mod:`~services.recorder.mcap_reader`, import neither zenoh nor asyncio; the
shells are :mod:`~services.recorder.service` (the ``recorder`` service) and
:mod:`~services.recorder.replay`. Nothing is imported here, so that offline tools
can read recordings without loading the bus.
"""
