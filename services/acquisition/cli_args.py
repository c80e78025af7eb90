"""The options of ``mimics features``.

Kept apart from ``offline.py``, whose feature cores import scipy: every ``mimics``
process builds the parser, including each child of ``mimics up``.
"""

from __future__ import annotations

import argparse

__all__ = ["add_features_arguments"]


def add_features_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``features`` options to ``parser``."""
    parser.add_argument("file", metavar="FILE", help="a CSV with a header row, or a WFDB .hea/.dat")
    parser.add_argument("--rate", type=float, metavar="HZ", help="Hz (CSV; WFDB: from the header)")
    parser.add_argument(
        "--columns",
        required=True,
        metavar="ECG=col,EDA=col,RSP=col[,TEMP=col]",
        help="which column holds which signal",
    )
    parser.add_argument("--window", type=float, metavar="S", help="window length (default: whole)")
    parser.add_argument("--step", type=float, metavar="S", help="step between windows (default: S)")
    parser.add_argument("--json", action="store_true", help="JSON lines instead of a table")
    parser.add_argument("--peaks", metavar="OUT.csv", help="write R-peak times and sample indices")
    parser.add_argument(
        "--rr-artefacts",
        choices=("reject", "correct"),
        default="reject",
        help="drop ectopic/artefactual RR intervals (default) or first correct the beats "
        "(Lipponen & Tarvainen 2019, as Kubios)",
    )
    return parser
