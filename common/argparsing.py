"""An argument parser that raises instead of exiting, for ``*_main(argv)`` entry points.

The offline commands (``simulate-dataset``, ``evaluate-loop``, ``rl-bench``, …) can be
called from Python with an option list; a bad option then raises :class:`ArgumentError`
(a ``ValueError`` whose message starts with the command's name) instead of printing
usage and ending the interpreter. ``mimics`` turns it into one line and exit code 2.
"""

from __future__ import annotations

import argparse

__all__ = ["ArgumentError", "RaisingParser", "family_models", "level_list", "level_range"]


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


def family_models(text: str) -> tuple[str, ...]:
    """``--models``: comma-separated members of the family of simulated people
    (``common/sim/family.py``) or the groups ``training``, ``held-out`` and ``all``;
    in order, without repeats."""
    # imported here: the family pulls in the virtual subject, which a parser must not
    from common.sim.family import HELD_OUT_MODELS, MODELS, TRAINING_MODELS

    groups = {"held-out": HELD_OUT_MODELS, "training": TRAINING_MODELS, "all": tuple(MODELS)}
    out: list[str] = []
    for x in (x.strip() for x in text.split(",")):
        if x in groups:
            out += groups[x]
        elif x in MODELS:
            out.append(x)
        elif x:
            raise argparse.ArgumentTypeError(
                f"unknown model {x!r}; known: {', '.join(MODELS)}, or held-out, training, all"
            )
    if not out:
        raise argparse.ArgumentTypeError("give at least one model")
    return tuple(dict.fromkeys(out))


def level_range(text: str) -> tuple[int, int]:
    """``--levels``: a game's ``LOW,HIGH`` levels, low < high."""
    try:
        lo, hi = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LOW,HIGH (e.g. 1,7), got {text!r}") from None
    if not lo < hi:
        raise argparse.ArgumentTypeError(f"expected LOW < HIGH, got {text!r}")
    return lo, hi


def level_list(text: str) -> tuple[int, ...]:
    """``--start-levels``: comma-separated integer levels."""
    try:
        out = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated levels, got {text!r}") from None
    if not out:
        raise argparse.ArgumentTypeError("give at least one level")
    return out
