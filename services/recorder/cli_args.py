"""The options of ``mimics record``, ``replay`` and ``inspect``.

Kept apart from the recorder's modules so that building the ``mimics`` parser
imports neither zenoh sessions nor the MCAP libraries: every ``mimics`` process
builds it, including each child of ``mimics up``.
"""

from __future__ import annotations

import argparse

__all__ = ["add_inspect_arguments", "add_record_arguments", "add_replay_arguments"]


def add_record_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``record`` options to ``parser``."""
    parser.add_argument("out", metavar="OUT.mcap")
    parser.add_argument("--keys", metavar="EXPR", help="key expression (default: <prefix>/**)")
    parser.add_argument(
        "--all-payloads", action="store_true",
        help="store every payload byte for byte, also those no message type decodes "
        "(default: such payloads are counted, not stored)",
    )  # fmt: skip
    return parser


def add_replay_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``replay`` options to ``parser``."""
    parser.add_argument("input", metavar="IN.mcap")
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--speed", type=float, default=1.0, metavar="X", help="time scale (2 = 2×)")
    g.add_argument("--fast", action="store_true", help="as fast as possible, lossless")
    parser.add_argument(
        "--remap", metavar="FROM=TO", help="replace a key prefix, e.g. mimics/s1=x/s9"
    )
    return parser


def add_inspect_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``inspect`` options to ``parser``."""
    parser.add_argument("input", metavar="IN.mcap")
    parser.add_argument(
        "--repair", metavar="OUT.mcap", help="copy what is readable into a new file"
    )
    return parser
