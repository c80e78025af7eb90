"""``[service.state_estimator]``: the estimator's settings and packaged model, without the shell.

In a module of its own so that offline code (``evaluate-loop``) finds the packaged
model and reads the same settings as the service without importing zenoh.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import msgspec

from common.ball_game import GAME_LEVELS

__all__ = ["DEFAULT_MODEL", "GAIT_MODEL", "PACKAGED", "EstimatorSettings", "model_file"]

#: the packaged model (`make model`): a weighted vote of KALDAs over the 33 variables
DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / "default.npz"
#: the packaged gait model: a weighted vote of ADIMs over the gait station's ``all`` (29
#: variables; README, "The gait station")
GAIT_MODEL = DEFAULT_MODEL.with_name("gait.npz")
#: ``model_path = "packaged:<name>"``: a packaged model by name, wherever the project is
#: installed (a relative path in a station file would depend on the working directory)
PACKAGED: dict[str, Path] = {"default": DEFAULT_MODEL, "gait": GAIT_MODEL}


def model_file(model_path: str) -> Path:
    """The model file ``model_path`` names: "" the packaged default, ``packaged:NAME`` a
    packaged model (ValueError naming the known ones), else the path itself."""
    if not model_path:
        return DEFAULT_MODEL
    if model_path.startswith("packaged:"):
        name = model_path.removeprefix("packaged:")
        if name not in PACKAGED:
            raise ValueError(f"no packaged model {name!r} (packaged: {', '.join(PACKAGED)})")
        return PACKAGED[name]
    return Path(model_path)


class EstimatorSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """``[service.state_estimator]``: which model, how long to wait, who commands."""

    model_path: str = ""  # a model from `mimics train`; "" = the packaged default (the arm's);
    # "packaged:gait" the gait station's (models/gait.npz, GAIT_MODEL): model_file()
    estimator: str = "fusion"  # the <estimator> of state/<estimator>; the default model is
    # a weighted vote of KALDAs over all 33 variables (`make model`)
    adapt: bool = True  # adaptive models learn from the subject's answers
    deadline_s: Annotated[float, msgspec.Meta(gt=0, le=120)] = 10.0
    controller: Literal["ada", "none"] = "ada"
    levels: tuple[int, int] = GAME_LEVELS  # the range commands are clipped to: the game's
    # after a period's verdict, wait this long for the person's answer to fuse it with;
    # then decide without it
    answer_wait_s: Annotated[float, msgspec.Meta(ge=0, le=60)] = 8.0
    max_step: Annotated[int, msgspec.Meta(ge=1, le=5)] = 2  # the bridge's rule
    # the game's performance curve for ada's band estimate (`mimics fit-performance`);
    # "" = the packaged one, the simulated game's
    performance_curve: str = ""
    # arousal, valence and effort of each task period by fuzzy inference, on state/fuzzy
    # (fuzzy.py); false: not computed nor published
    fuzzy: bool = True
    # a heart-rate model (`mimics hr-model fit --out FILE`): per period the predicted heart
    # rate from features/gait (from the session's measured resting rate) and the residual, on
    # features/hr_model; a model of d_hr_residual_bpm needs it; "" = off
    hr_model_path: str = ""

    def __post_init__(self) -> None:
        if self.estimator in ("compact", "fuzzy"):  # keys of their own: state/compact, state/fuzzy
            raise ValueError(f"estimator {self.estimator!r} names another key; choose another")
        lo, hi = self.levels
        if not lo < hi:
            raise ValueError(f"levels must be (low, high) with low < high, got {self.levels}")
