"""`mimics haptics-stats` over recorded sessions: rows from MCAP, tables against scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from common import messages as m
from common.features import PARAMETER_NAMES, PERIOD_NAMES
from common.sim import SubjectParams, VirtualSubject
from services.cli import main
from services.haptics.sessions import session_row
from services.recorder.mcap_writer import McapRecorder

PREFIX = "mimics/s1"


def _session(path, population: str, assisted: bool, work: list[float], ce: float) -> None:  # type: ignore[no-untyped-def]
    """A recording with a subject, assistance states, trials and one period aggregate."""
    rec = McapRecorder(str(path))
    t = 10**18
    subject = VirtualSubject(SubjectParams.sample(population, seed=1))
    rec.write(f"{PREFIX}/sim/subject", m.encode(subject.latent(t_ns=t)), t)
    mode = "adaptive" if assisted else ""
    for i in range(5):
        state = m.AssistanceState(stiffness=10.0, completion_time=1.0, force=1.0,
                                  force_max=40.0, mode=mode, seq=i, t_ns=t + i)  # fmt: skip
        rec.write(f"{PREFIX}/haptics/assistance", m.encode(state), t + i)
    for i, w in enumerate(work):
        values = [math.nan] * len(PARAMETER_NAMES)
        values[PARAMETER_NAMES.index("work_toward_j")] = w
        tp = m.TrialParameters(
            trial=i, period=1, t_start_ns=t, t_end_ns=t + 1, success=True,
            names=list(PARAMETER_NAMES), values=values, seq=i, t_ns=t + 10 + i,
        )  # fmt: skip
        rec.write(f"{PREFIX}/haptics/trial", m.encode(tp), t + 10 + i)
    agg = [math.nan] * len(PERIOD_NAMES)
    agg[PERIOD_NAMES.index("catching_efficiency")] = ce
    tp = m.TrialParameters(trial=-1, period=1, t_start_ns=t, t_end_ns=t + 1, success=False,
                           names=list(PERIOD_NAMES), values=agg, seq=99, t_ns=t + 100)  # fmt: skip
    rec.write(f"{PREFIX}/haptics/trial", m.encode(tp), t + 100)
    rec.finish()


@pytest.fixture
def sessions(tmp_path):  # type: ignore[no-untyped-def]
    plan = [  # population, assisted, per-trial work, CE
        ("healthy", False, [2.0, 2.2], 0.9), ("healthy", False, [2.4], 0.8),
        ("healthy", True, [1.9, 2.1], 1.0),
        ("chronic_stroke", True, [1.0, 1.2], 0.6), ("chronic_stroke", False, [1.4], 0.5),
        ("chronic_stroke", True, [0.8, 1.0], 0.4),
    ]  # fmt: skip
    paths = []
    for i, (pop, assisted, work, ce) in enumerate(plan):
        p = tmp_path / f"s{i}.mcap"
        _session(p, pop, assisted, work, ce)
        paths.append(p)
    return paths, plan


def test_session_row_reads_means_fields_and_assistance(sessions):  # type: ignore[no-untyped-def]
    paths, _ = sessions
    row = session_row(paths[0])
    assert row["population"] == "healthy" and row["assistance"] == "off"
    assert row["session"] == "s0" and row["n_trials"] == 2
    assert row["work_toward_j"] == pytest.approx(2.1)
    assert row["catching_efficiency"] == pytest.approx(0.9)
    assert math.isnan(row["deviation_error"])  # type: ignore[arg-type]
    assert session_row(paths[3])["assistance"] == "on"


def test_haptics_stats_table_matches_scipy(sessions, capsys):  # type: ignore[no-untyped-def]
    """Mean ± SD per population and the Welch t-test equal scipy on the session means."""
    paths, plan = sessions
    assert (
        main(["haptics-stats", *map(str, paths), "--group-by", "population", "--digits", "3"]) == 0
    )
    out = capsys.readouterr().out
    work = {
        g: np.array([np.mean(w) for pop, _, w, _ in plan if pop == g])
        for g in ("healthy", "chronic_stroke")
    }
    t, _ = stats.ttest_ind(work["healthy"], work["chronic_stroke"], equal_var=False)
    line = next(ln for ln in out.splitlines() if ln.startswith("| work_toward_j"))
    assert f"{work['healthy'].mean():.3f} ± {work['healthy'].std(ddof=1):.3f}" in line
    assert f"{work['chronic_stroke'].mean():.3f} ± {work['chronic_stroke'].std(ddof=1):.3f}" in line
    assert f"{t:.3f}" in line
    assert "healthy (n=3)" in out and "chronic_stroke (n=3)" in out


def test_haptics_stats_two_fields_and_bad_field(sessions, capsys):  # type: ignore[no-untyped-def]
    paths, _ = sessions
    assert main(["haptics-stats", *map(str, paths), "--group-by", "population,assistance"]) == 0
    out = capsys.readouterr().out
    assert "healthy/off (n=2)" in out and "chronic_stroke/on (n=2)" in out
    assert "| F |" in out or " F " in out  # four groups: one-way ANOVA
    assert main(["haptics-stats", *map(str, paths), "--group-by", "colour"]) == 2
    assert "no field colour" in capsys.readouterr().err
