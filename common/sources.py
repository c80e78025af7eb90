"""The controllers' sources and the one rule about who may command (DESIGN §1, §8).

A command on the bus (``command/difficulty`` to the bridge, ``command/gait`` to the gait
robot) carries the ``source`` of the controller that decided it: ``protocol`` (the
session's own moves), ``ada`` (the state estimator), ``rl`` (the RL agent) or ``manual``
(an operator). One controller is *active* at a time (or none: ``fixed``), and the same
rule holds wherever commands are taken:

* a ``protocol`` command from the bus is **forged**: the protocol controller lives inside
  the service that applies it, so a command wearing its name came from someone else;
  refused, counted and logged;
* a command from a source that is not the active one is **ignored** (counted): several
  controllers running side by side is normal;
* the active source's command is **applied**, through the applier's own safety rules.

Pure: the standard library and :mod:`common.messages`.
"""

from __future__ import annotations

from typing import Literal, get_args

from common.messages import ControllerSource

__all__ = [
    "ACTIVE_SOURCES",
    "PROTOCOL",
    "SOURCES",
    "ActiveSource",
    "CommandSource",
    "Verdict",
    "check_source",
    "forged",
    "screen",
]

CommandSource = ControllerSource
ActiveSource = Literal["protocol", "ada", "rl", "manual", "fixed"]
SOURCES: tuple[str, ...] = get_args(CommandSource)
ACTIVE_SOURCES: tuple[str, ...] = get_args(ActiveSource)
#: the session's own controller: never a source from the bus
PROTOCOL = "protocol"

Verdict = Literal["apply", "forged", "ignored"]


def check_source(source: str, allowed: tuple[str, ...], what: str) -> None:
    """``ValueError`` unless ``source`` is one of ``allowed`` (``what`` names it)."""
    if source not in allowed:
        raise ValueError(f"{what} must be one of {allowed}, got {source!r}")


def forged(source: str) -> bool:
    """True for a command from the bus that claims the session's own controller."""
    return source == PROTOCOL


def screen(source: str, active: str) -> Verdict:
    """What to do with a command from the bus by ``source`` while ``active`` is in charge."""
    if forged(source):
        return "forged"
    return "apply" if source == active else "ignored"
