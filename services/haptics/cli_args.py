"""The options of ``mimics haptics-stats``.

Kept apart from ``group_stats.py``, which imports scipy: every ``mimics`` process
builds the parser, including each child of ``mimics up``.
"""

from __future__ import annotations

import argparse

__all__ = ["add_haptics_stats_arguments"]


def add_haptics_stats_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``haptics-stats`` options to ``parser``."""
    parser.add_argument("sessions", nargs="+", metavar="SESSION.mcap", help="recordings")
    parser.add_argument(
        "--group-by",
        required=True,
        metavar="FIELD[,FIELD]",
        help="population, subject, assistance (on/off), session, station, …",
    )
    parser.add_argument("--groups", metavar="G1,G2[,G3]", help="which groups, in column order")
    parser.add_argument("--digits", type=int, default=2, help="decimals in the table")
    return parser
