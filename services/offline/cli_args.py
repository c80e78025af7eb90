"""The options of ``mimics simulate-dataset``, ``evaluate-loop`` and ``fit-performance``.

Kept apart from the simulations, which import the feature cores: every ``mimics``
process builds the parser, including each child of ``mimics up``. The controllers
and populations that ``evaluate-loop`` offers are declared here for the same
reason; :mod:`services.offline.evaluate_loop` uses (and re-exports) them.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence

from common.argparsing import family_models, level_list, level_range
from common.sim.populations import POPULATION_ALIASES
from services.rl_agent.cli_args import PRIOR_SESSIONS

__all__ = [
    "CONTROLLERS",
    "POPULATIONS",
    "RL_PRETRAIN_SESSIONS",
    "add_evaluate_loop_arguments",
    "add_fit_performance_arguments",
    "add_simulate_arguments",
]

CONTROLLERS: tuple[str, ...] = ("fixed", "protocol", "ada", "rl")
POPULATIONS: tuple[str, ...] = ("healthy", "subacute_stroke", "chronic_stroke")
#: DifficultyEnv sessions evaluate-loop pre-trains the rl prior on: rl-train's default
RL_PRETRAIN_SESSIONS = PRIOR_SESSIONS


def add_simulate_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``simulate-dataset`` options to ``parser``."""
    parser.add_argument("--subjects", type=int, required=True, help="number of virtual subjects")
    parser.add_argument(
        "--population",
        required=True,
        choices=("healthy", "subacute", "chronic"),
        help="population preset",
    )
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: all CPUs)")
    parser.add_argument("--periods", type=int, default=6, help="task periods (default 6)")
    parser.add_argument("--period-s", type=float, default=120.0, help="period length, s (120)")
    parser.add_argument("--rest-s", type=float, default=120.0, help="rest baseline, s (120)")
    parser.add_argument(
        "--start-level", type=int, default=None, help="first level (default: near capability)"
    )
    parser.add_argument("--adaptive", action="store_true", help="adaptive assistance on")
    parser.add_argument("--robot-rate", type=float, default=200.0, help="robot rate, Hz (200)")
    parser.add_argument("--schedule", type=_levels, default=None, metavar="L1,L2|random",
                        help="fixed levels, one period each (e.g. 1,3,5,7), whatever the "
                        "subject answers; --periods is then their number; random: --periods "
                        "levels drawn per subject, each level once before any repeats")  # fmt: skip
    parser.add_argument("--answers", choices=("binary", "three", "ternary"), default="binary",
                        help="binary: harder/easier, the study's protocol (default); three: "
                        "harder/same/easier, 'same' holds the level and is a label "
                        "(ternary: the same)")  # fmt: skip
    parser.add_argument("--station-type", choices=("arm", "gait"), default="arm",
                        help="arm: the ball game, amplifier and haptic robot (default); "
                        "gait: a virtual walker in the simulated Lokomat at gait levels 1-7 "
                        "(gait_station.py; --robot-rate is the Lokomat's)")  # fmt: skip
    return parser


def _levels(text: str) -> tuple[int, ...] | str:
    if text.strip() == "random":
        return "random"
    try:
        out = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected levels like 1,3,5,7, got {text!r}") from None
    if not out:
        raise argparse.ArgumentTypeError(f"expected levels like 1,3,5,7, got {text!r}")
    return out


def _csv(choices: Sequence[str]) -> Callable[[str], tuple[str, ...]]:
    def parse(text: str) -> tuple[str, ...]:
        items = tuple(x.strip() for x in text.split(",") if x.strip())
        bad = [x for x in items if x not in choices]
        if bad or not items:
            raise argparse.ArgumentTypeError(
                f"expected a comma-separated list of {', '.join(choices)}, got {text!r}"
            )
        return items

    return parse


def add_evaluate_loop_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``evaluate-loop`` options to ``parser``."""
    parser.add_argument("--station-type", choices=("arm", "gait"), default="arm",
                        help="arm: the ball game and the haptic robot (default); gait: virtual "
                        "walkers in the simulated Lokomat, rl the effort task "
                        "(evaluate_loop_gait.py)")  # fmt: skip
    parser.add_argument("--subjects", type=int, default=4, help="subjects per population (4)")
    parser.add_argument(
        "--populations",
        type=_csv(tuple(POPULATION_ALIASES)),
        default=None,
        help="comma-separated: healthy,subacute,chronic (default all three; gait: chronic)",
    )
    parser.add_argument(
        "--controllers",
        type=_csv(CONTROLLERS),
        default=CONTROLLERS,
        help="comma-separated: fixed,protocol,ada,rl (default all)",
    )
    parser.add_argument("--periods", type=int, default=6, help="task periods (6)")
    parser.add_argument("--period-s", type=float, default=120.0, help="period length, s (120)")
    parser.add_argument("--rest-s", type=float, default=120.0, help="rest baseline, s (120)")
    parser.add_argument("--seed", type=int, default=0, help="seed (0)")
    parser.add_argument("--workers", type=int, default=None, help="processes (all CPUs)")
    parser.add_argument(
        "--rl-pretrain",
        type=int,
        default=RL_PRETRAIN_SESSIONS,
        help="DifficultyEnv sessions to pre-train rl on (other subjects; 0 = none; "
        f"{RL_PRETRAIN_SESSIONS})",
    )
    parser.add_argument(
        "--models",
        type=family_models,
        default=("reference",),
        help="members of the family of simulated people (common/sim/family.py), "
        "comma-separated, or held-out, training, all (default reference)",
    )
    parser.add_argument(
        "--start-levels",
        type=level_list,
        default=(4,),
        help="comma-separated start levels; fixed holds each (default 4)",
    )
    parser.add_argument(
        "--answers",
        choices=("ternary", "binary"),
        default="ternary",
        help="harder/same/easier, or the study's harder/easier (default ternary)",
    )
    parser.add_argument(
        "--no-haptics", action="store_true", help="no robot: the estimator has no haptic family"
    )
    parser.add_argument(
        "--performance-curve", default="", metavar="FILE",
        help="ada's and rl's performance curve (mimics fit-performance; default: packaged)",
    )  # fmt: skip
    parser.add_argument(
        "--perf-shift", type=float, default=0.0, metavar="LEVELS",
        help="every person plays as if each level were this many reference levels harder "
        "(a game unlike the simulated one; default 0)",
    )  # fmt: skip
    parser.add_argument(
        "--calibration-periods", type=int, default=0, metavar="K",
        help="the first K task periods move as the study's data-collection protocol did "
        "(1 or 2 levels at random in the answered direction) while ada and rl observe "
        "and learn (default 0)",
    )  # fmt: skip
    parser.add_argument(
        "--family",
        action="store_true",
        help="the held-out models from start levels 2, 4, 6 with binary answers "
        "(overrides --models, --start-levels, --answers)",
    )
    parser.add_argument(
        "--ada-model", default="auto", metavar="auto|train|FILE",
        help="gait: ada's model; auto: the packaged gait model when it holds none of the "
        "evaluated walkers, else one trained in the run (default); train: trained in the run",
    )  # fmt: skip
    parser.add_argument(
        "--ada-train", type=int, default=12, metavar="N",
        help="gait: walkers per population ada's model is trained on in the run (12)",
    )  # fmt: skip
    parser.add_argument(
        "--effort-train", type=int, default=100, metavar="N",
        help="gait: effort-task sessions rl is trained on, other walkers (100)",
    )  # fmt: skip
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    return parser


def add_fit_performance_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``fit-performance`` options to ``parser``."""
    parser.add_argument("files", nargs="+", help="recordings (.mcap) or period tables (.csv)")
    parser.add_argument("--out", default="", help="write the curve here (JSON)")
    parser.add_argument(
        "--levels", type=level_range, default=(1, 7), help="the game's levels LOW,HIGH (1,7)"
    )
    parser.add_argument(
        "--free", choices=("shift", "all"), default="shift",
        help="fit one shift of the packaged curve (default) or all six parameters",
    )  # fmt: skip
    parser.add_argument("--json", action="store_true", help="the result as JSON on stdout")
    return parser
