"""The options of ``mimics monitor``.

Kept apart from ``service.py``, which imports rerun: every ``mimics`` process
builds the parser, including each child of ``mimics up``.
"""

from __future__ import annotations

import argparse

__all__ = ["add_monitor_arguments"]


def add_monitor_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``monitor`` options to ``parser``."""
    parser.add_argument("--save", metavar="FILE.rrd", help="write everything to an .rrd file")
    parser.add_argument("--serve", type=int, metavar="PORT", help="serve gRPC for a viewer to join")
    parser.add_argument(
        "--viewer",
        metavar="URL",
        help="connect to a running viewer "
        "(rerun+http://HOST:PORT/proxy; `--connect URL` does the same)",
    )
    parser.add_argument(
        "--spawn", action="store_true", help="spawn a local viewer (needs a display)"
    )
    return parser
