"""An argument parser that raises instead of exiting, for ``*_main(argv)`` entry points.

The offline commands (``simulate-dataset``, ``evaluate-loop``, ``rl-bench``, …) can be
called from Python with an option list; a bad option then raises :class:`ArgumentError`
(a ``ValueError`` whose message starts with the command's name) instead of printing
usage and ending the interpreter. ``mimics`` turns it into one line and exit code 2.
"""

from __future__ import annotations

import argparse

__all__ = ["ArgumentError", "RaisingParser"]


class ArgumentError(ValueError):
    """A bad command-line option: the message names the command and the option."""


class RaisingParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose errors raise :class:`ArgumentError`.

    ``name`` (default: ``prog`` without a leading ``mimics``) starts every message.
    """

    def __init__(self, *args: object, name: str | None = None, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.command = name or self.prog.removeprefix("mimics ").strip()

    def error(self, message: str) -> None:  # type: ignore[override]
        raise ArgumentError(f"{self.command}: {message}")
