"""Building the `mimics` parser stays light: every `mimics` process, and every child of
`mimics up`, builds it before running anything, so it must not pay for scipy (about a
second), rerun, the MCAP libraries or the numerical cores."""

from __future__ import annotations

import subprocess
import sys

from tests.support import REPO

HEAVY = ("scipy", "rerun", "mcap", "services.acquisition.features", "services.haptics.modes")

_PROBE = f"""
import contextlib, io, sys
from services import cli
parser = cli.build_parser()
for command in cli.COMMANDS:
    with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()):
        parser.parse_args([command.name, "--help"])
print(",".join(m for m in {HEAVY!r} if m in sys.modules))
"""


def test_parser_and_every_help_import_nothing_heavy() -> None:
    """`mimics --help` and `mimics <command> --help` import none of HEAVY."""
    out = subprocess.run(
        [sys.executable, "-c", _PROBE], cwd=REPO, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "", f"imported while building the parser: {out.stdout}"
