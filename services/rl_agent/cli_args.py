"""The options of ``mimics rl-bench`` and ``mimics rl-train`` (difficulty tasks and ``effort``).

Kept apart from ``mountain_car.py`` and ``pretrain.py``, which import the agent and
the virtual subject: every ``mimics`` process builds the parser, including each
child of ``mimics up``.
"""

from __future__ import annotations

import argparse

from common.argparsing import family_models, level_list
from common.sim.populations import POPULATION_ALIASES

__all__ = [
    "EFFORT_IMPAIRMENT",
    "EFFORT_SESSIONS",
    "EFFORT_WALKERS",
    "PRIOR_SESSIONS",
    "add_rl_bench_arguments",
    "add_rl_train_arguments",
]

#: sessions a population prior is trained on: for ``band`` on the family's training models,
#: a 200-session prior held 73 % of a chronic set's periods 3-6 in band, a 1000-session one 90 %
PRIOR_SESSIONS = 1000
#: the effort task's training: sessions (of 25 decisions of 60 s), walkers, their impairments
EFFORT_SESSIONS = 100
EFFORT_WALKERS = 30
EFFORT_IMPAIRMENT = (0.3, 0.7)
TASK_CHOICES = ("band", "preference", "performance", "scl", "effort")


def _impairment_range(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO,HI, got {text!r}") from None
    if not 0.0 <= lo <= hi <= 1.0:
        raise argparse.ArgumentTypeError(f"expected 0 <= LO <= HI <= 1, got {text!r}")
    return lo, hi


def add_rl_bench_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``rl-bench`` arguments to ``parser``."""
    parser.add_argument("problem", choices=("mountain-car",), help="the benchmark")
    parser.add_argument("--lam", type=float, default=0.9, help="trace decay λ (0.9)")
    parser.add_argument(
        "--alpha", type=float, default=1.0, help="step size times the number of tilings (1.0)"
    )
    parser.add_argument("--episodes", type=int, default=50, help="episodes per run (50)")
    parser.add_argument("--seeds", type=int, default=10, help="runs, one seed each (10)")
    parser.add_argument("--seed0", type=int, default=0, help="first seed (0)")
    parser.add_argument(
        "--max-steps", type=int, default=10_000, help="cut an episode after this many (10000)"
    )
    parser.add_argument("--json", action="store_true", help="one JSON object instead of text")
    return parser


def add_rl_train_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``rl-train`` options to ``parser``."""
    parser.add_argument(
        "--task",
        choices=TASK_CHOICES,
        default=None,
        help="the task to train for (default: [service.rl_agent] task); effort: the gait "
        "station's (speed and guidance on virtual walkers in the simulated Lokomat)",
    )
    parser.add_argument(
        "--population",
        default=None,
        choices=sorted(POPULATION_ALIASES),
        help="who to train on (required for the difficulty tasks; effort: chronic)",
    )
    parser.add_argument("-o", "--out", required=True, help="the agent file to write (.npz)")
    parser.add_argument(
        "--sessions",
        type=int,
        default=None,
        help=f"training sessions ({PRIOR_SESSIONS}; effort {EFFORT_SESSIONS})",
    )
    parser.add_argument(
        "--subjects",
        type=int,
        default=None,
        help=f"virtual subjects (20; effort: {EFFORT_WALKERS} walkers)",
    )
    parser.add_argument("--seed", type=int, default=0, help="draws the subjects (0)")
    parser.add_argument(
        "--impairment",
        type=_impairment_range,
        default=EFFORT_IMPAIRMENT,
        help="effort: the walkers' impairments, drawn uniformly in LO,HI (0.3,0.7)",
    )
    parser.add_argument(
        "--decisions",
        type=int,
        default=25,
        help="effort: decisions of 60 s per training session, after its 7-min warm-up (25)",
    )
    parser.add_argument(
        "--evaluate",
        type=int,
        default=0,
        help="effort: then play N held-out walkers as the station does, rl against fixed "
        "guidance (0: none)",
    )
    parser.add_argument(
        "--models",
        type=family_models,
        default=None,
        help="members of the family of simulated people (common/sim/family.py) to draw "
        "the subjects from, comma-separated, or training, held-out, all (default: training)",
    )
    parser.add_argument(
        "--answers",
        choices=("binary", "ternary"),
        default="ternary",
        help="the question's answers: harder/easier (the study's) or harder/same/easier "
        "(default ternary)",
    )
    parser.add_argument(
        "--start-levels",
        type=level_list,
        default=None,
        help="comma-separated start levels, taken in turn (default: the middle level)",
    )
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    return parser
