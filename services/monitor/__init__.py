"""Live monitoring of a station in rerun (see README.md).

The core, :mod:`~services.monitor.rerun_log`, imports neither zenoh nor asyncio
(it maps messages to rerun entities); :mod:`~services.monitor.blueprint` lays out
the viewer; :mod:`~services.monitor.service` is the ``monitor`` service. Nothing
is imported here, so that offline tools can log to rerun without loading the bus.
"""
