"""State-estimator benchmark: per-sample update and decision cost, the full LOSO evaluation.

Run with ``.venv/bin/python tests/bench/estimator.py [--quick] [--out FILE]``.
See ``tests/bench/README.md`` for how to read the figures.

Every case runs in a fresh *worker process* (spawned, killed by pid when it
overruns). Timed variants are interleaved within their worker (the order rotates
every repetition) and the medians reported, so that ratios to the baseline (a plain
numpy rank-one update) are measured under the same load. Nothing is asserted: the
goals are printed as PASS/MISS lines and recorded in the JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import datetime as dt
import itertools
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from benchlib import Worker as _Worker
from benchlib import finite, machine, median, run_in_worker, table, write_json

N_VARS = 33  # variables.ALL_NAMES
P_BASELINE = N_VARS + 1  # KALDA's weights [b, w]; ADIM's extended covariance is (p+1)²
N_TRAIN = 132  # 22 subjects × 6 periods: a LOSO training set of the 23-subject dataset
POPULATION = "chronic_stroke"
SEED = 1
REST_S = PERIOD_S = 120.0  # the protocol: a 2-min rest, 2-min periods (LF needs 120 s)
N_PERIODS = 6
SIM_WORKERS = 2
FULL_SUBJECTS, QUICK_SUBJECTS = 23, 4
GOAL_PER_CALL_X = 10.0  # one-sample partial_fit: ≤ 10 × the rank-one update it contains
GOAL_SPEEDUP = 1.5  # evaluate(workers=2) ÷ evaluate(workers=1) on 2 CPUs

# ---------------------------------------------------------------------------
# Worker processes
# ---------------------------------------------------------------------------


_MODULE = Path(__file__).stem  # what a spawned worker imports to find its op


def Worker(op: str, **kwargs: Any) -> _Worker:
    """A spawned process running this module's ``op`` (benchlib.Worker)."""
    return _Worker(_MODULE, op, daemon=False, **kwargs)


def in_worker(op: str, timeout: float, **kwargs: Any) -> dict[str, Any] | None:
    """Run this module's ``op`` in a fresh process; its ``result`` (None if it failed)."""
    return run_in_worker(_MODULE, op, timeout, daemon=False, **kwargs)


def _own_group() -> None:
    """Lead a process group, so that an overrun kills the worker's own children too."""
    with contextlib.suppress(OSError):
        os.setpgid(0, 0)


# ---------------------------------------------------------------------------
# 1. Per-sample cost: partial_fit and decision_function, 33 variables
# ---------------------------------------------------------------------------


def synthetic(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` rows of 33 correlated variables, two classes shifted apart, string labels."""
    y = np.where(np.arange(n) % 2 == 0, "easier", "harder")
    rng.shuffle(y)
    mix = rng.normal(size=(N_VARS, N_VARS)) / math.sqrt(N_VARS) + np.eye(N_VARS)
    X = rng.normal(size=(n, N_VARS)) @ mix + np.where(y == "harder", 0.5, -0.5)[:, None]
    scale = np.logspace(-1, 2, N_VARS)  # variables of very different units, as the real ones
    return X * scale, y


def update_case(conn: Any, n_calls: int, n_vote_calls: int, reps: int) -> None:
    from services.state_estimator.methods import make

    rng = np.random.default_rng(SEED)
    Xtr, ytr = synthetic(N_TRAIN, rng)
    Xte, yte = synthetic(n_calls, rng)
    rows = [Xte[i : i + 1] for i in range(n_calls)]
    labels = [yte[i : i + 1] for i in range(n_calls)]
    fitted = {
        (m, vote): make(m, vote=vote).fit(Xtr, ytr)
        for m in ("lda", "qda", "kalda", "adim")
        for vote in (False, True)
    }
    pc = time.perf_counter_ns

    def baseline() -> tuple[int, int]:
        A = np.zeros((P_BASELINE, P_BASELINE))
        g = rng.normal(size=P_BASELINE) * 1e-3
        outer = np.outer
        t0 = pc()
        for _ in range(n_calls):
            A -= outer(g, g)
        return pc() - t0, n_calls

    def pf_one(key: tuple[str, bool], n: int) -> Any:
        def run() -> tuple[int, int]:
            m = copy.deepcopy(fitted[key])  # a fresh state every repetition (untimed)
            pf = m.partial_fit
            t0 = pc()
            for x, y in zip(rows[:n], labels[:n], strict=True):
                pf(x, y)
            return pc() - t0, n

        return run

    def pf_all(key: tuple[str, bool]) -> Any:
        def run() -> tuple[int, int]:
            m = copy.deepcopy(fitted[key])
            t0 = pc()
            m.partial_fit(Xte, yte)
            return pc() - t0, n_calls

        return run

    def decision(key: tuple[str, bool], n: int) -> Any:
        m = fitted[key]

        def run() -> tuple[int, int]:
            df = m.decision_function
            t0 = pc()
            for x in rows[:n]:
                df(x)
            return pc() - t0, n

        return run

    fns: dict[str, Any] = {"baseline": baseline}
    for m in ("kalda", "adim"):
        fns[f"{m} partial_fit 1"] = pf_one((m, False), n_calls)
        fns[f"{m} partial_fit all"] = pf_all((m, False))
        fns[f"vote {m} partial_fit 1"] = pf_one((m, True), n_vote_calls)
    for m in ("lda", "qda", "kalda", "adim"):
        fns[f"{m} decision"] = decision((m, False), n_calls)
        fns[f"vote {m} decision"] = decision((m, True), n_vote_calls)
    for fn in fns.values():  # warm-up
        fn()
    us: dict[str, list[float]] = {k: [] for k in fns}
    for rep in range(reps):
        order = list(fns)
        order = order[rep % len(order) :] + order[: rep % len(order)]
        for k in order:
            ns, n = fns[k]()
            us[k].append(ns / 1e3 / n)
    # the chunked update must give what one sample per call gives (KALDA's docstring)
    same = {}
    for m in ("kalda", "adim"):
        a, b = copy.deepcopy(fitted[(m, False)]), copy.deepcopy(fitted[(m, False)])
        for x, y in zip(rows, labels, strict=True):
            a.partial_fit(x, y)
        b.partial_fit(Xte, yte)
        same[m] = float(np.max(np.abs(a.decision_function(Xte) - b.decision_function(Xte))))
    conn.send(
        {
            "result": dict(
                n_calls=n_calls,
                n_vote_calls=n_vote_calls,
                us=us,
                chunked_max_abs_diff=same,
                numpy=np.__version__,
            )
        }
    )


# ---------------------------------------------------------------------------
# 2. The dataset (simulated once, cached) and the full evaluation
# ---------------------------------------------------------------------------


def dataset_ok(path: Path, n_subjects: int) -> tuple[bool, str]:
    """Whether ``path`` holds the dataset this bench simulates, with ``n_subjects``."""
    from services.state_estimator.dataset import Dataset
    from services.state_estimator.variables import ALL_NAMES

    if not path.is_file():
        return False, "absent"
    try:
        ds = Dataset.load(path)
    except ValueError as exc:
        return False, str(exc)
    cfg = ds.info.get("config", {})
    want = dict(population=POPULATION, seed=SEED, rest_s=REST_S, period_s=PERIOD_S)
    if ds.X.shape != (n_subjects * N_PERIODS, N_VARS) or ds.names != ALL_NAMES:
        return False, f"shape {ds.X.shape}, expected {(n_subjects * N_PERIODS, N_VARS)}"
    if len(ds.subjects()) != n_subjects:
        return False, f"{len(ds.subjects())} subjects"
    bad = {k: cfg.get(k) for k, v in want.items() if cfg.get(k) != v}
    if bad:
        return False, f"simulated with {bad}"
    return True, "ok"


def simulate_case(conn: Any, n_subjects: int, workers: int, path: str) -> None:
    _own_group()
    from services.offline.simulate_dataset import simulate_dataset

    c0 = time.process_time()
    t0 = time.perf_counter()
    ds = simulate_dataset(
        n_subjects,
        POPULATION,
        seed=SEED,
        rest_s=REST_S,
        period_s=PERIOD_S,
        n_periods=N_PERIODS,
        workers=workers,
    )
    wall = time.perf_counter() - t0
    ds.save(path)
    conn.send(
        {
            "result": dict(
                wall_s=wall,
                parent_cpu_s=time.process_time() - c0,
                subject_s=ds.info["subject_s"],
                workers=ds.info["workers"],
                rows=len(ds),
            )
        }
    )


def eval_case(conn: Any, path: str, n_subjects: int, workers: int) -> None:
    _own_group()
    from services.state_estimator import evaluate
    from services.state_estimator.dataset import Dataset

    ds = Dataset.load(path)
    keep = ds.subjects()[:n_subjects]
    if len(keep) < len(ds.subjects()):
        ds = ds.rows(np.isin(ds.subject, keep))
    stamps: list[float] = []

    def progress(done: int, total: int) -> None:
        stamps.append(time.perf_counter())

    c0 = time.process_time()
    t0 = time.perf_counter()
    res = evaluate.evaluate(ds, workers=workers, progress=progress)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    jobs = [(s.method, s.vote, s.group) for s in res.scores]
    # per configuration: only in job order with one worker (progress follows completion)
    config_s = [b - a for a, b in itertools.pairwise(stamps)] if workers == 1 else []
    conn.send(
        {
            "result": dict(
                workers=workers,
                wall_s=wall,
                elapsed_s=res.elapsed_s,
                parent_cpu_s=cpu,
                subjects=res.n_subjects,
                periods=res.n_periods,
                configurations=len(res.scores),
                errors=[f"{m} {'vote' if v else 'multi'} {g}: {s.error}"
                        for (m, v, g), s in zip(jobs, res.scores, strict=True) if s.error],
                accuracy={f"{m}|{int(v)}|{g}": s.accuracy
                          for (m, v, g), s in zip(jobs, res.scores, strict=True)},
                jobs=[list(j) for j in jobs],
                config_s=config_s,
            )
        }
    )  # fmt: skip


# ---------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------


def fmt(x: float, digits: int = 3) -> str:
    if x != x:
        return "—"
    return f"{x:.{digits}g}" if abs(x) < 1e4 else f"{x:.0f}"


UPDATE_ROWS = {  # key -> label
    "baseline": f"baseline: A -= np.outer(g, g), p = {P_BASELINE}",
    "kalda partial_fit 1": "KALDA.partial_fit, 1 sample per call",
    "kalda partial_fit all": "KALDA.partial_fit, {n} samples in one call",
    "adim partial_fit 1": "ADIM.partial_fit, 1 sample per call",
    "adim partial_fit all": "ADIM.partial_fit, {n} samples in one call",
    "vote kalda partial_fit 1": "vote of 33 KALDA: partial_fit, 1 sample",
    "vote adim partial_fit 1": "vote of 33 ADIM: partial_fit, 1 sample",
    "lda decision": "LDA.decision_function, 1 sample",
    "qda decision": "QDA.decision_function, 1 sample",
    "kalda decision": "KALDA.decision_function, 1 sample",
    "adim decision": "ADIM.decision_function, 1 sample",
    "vote lda decision": "vote of 33 LDA: decision_function, 1 sample",
    "vote qda decision": "vote of 33 QDA: decision_function, 1 sample",
    "vote kalda decision": "vote of 33 KALDA: decision_function, 1 sample",
    "vote adim decision": "vote of 33 ADIM: decision_function, 1 sample",
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--out", default="bench-results/estimator.json", help="JSON results file")
    ap.add_argument("--quick", action="store_true", help="a short smoke run")
    args = ap.parse_args(argv)
    quick = args.quick
    n_calls, n_vote_calls, update_reps = (500, 50, 3) if quick else (2000, 200, 7)
    n_subjects = QUICK_SUBJECTS if quick else FULL_SUBJECTS
    eval_workers = (1,) if quick else (1, 2)
    eval_reps = 1 if quick else 3
    started = time.monotonic()
    info = machine(("numpy",))
    print(
        f"estimator benchmark ({'quick' if quick else 'full'}): {info['nproc']} CPUs, "
        f"Python {info['python']}, {info['versions']}",
        flush=True,
    )

    # 1. per-sample cost
    update = in_worker(
        "update_case", 300, n_calls=n_calls, n_vote_calls=n_vote_calls, reps=update_reps
    )
    print(f"  per-sample cost done at {time.monotonic() - started:.0f} s", flush=True)

    # 2a. the dataset: the 23-subject cache (its first subjects in --quick), else simulate
    results = Path("bench-results")
    results.mkdir(parents=True, exist_ok=True)
    full_path = results / f"estimator-dataset-{FULL_SUBJECTS}.npz"
    ok, why = dataset_ok(full_path, FULL_SUBJECTS)
    if quick and not ok:
        path = results / f"estimator-dataset-{QUICK_SUBJECTS}.npz"
        ok, why = dataset_ok(path, QUICK_SUBJECTS)
        sim_n = QUICK_SUBJECTS
    else:
        path, sim_n = full_path, FULL_SUBJECTS
    sim: dict[str, Any] | None = None
    sim_from_cache = ok
    if ok:
        from services.state_estimator.dataset import Dataset

        cached = Dataset.load(path).info
        sim = dict(
            wall_s=float(cached.get("wall_s", math.nan)),
            subject_s=[float(s) for s in cached.get("subject_s", [])],
            workers=int(cached.get("workers", 0)),
            rows=sim_n * N_PERIODS,
        )
        print(f"  dataset: reusing {path} ({sim_n} subjects)", flush=True)
    else:
        print(f"  dataset: simulating {sim_n} subjects into {path} ({why})", flush=True)
        sim = in_worker("simulate_case", 900, n_subjects=sim_n, workers=SIM_WORKERS, path=str(path))
        print(f"  simulation done at {time.monotonic() - started:.0f} s", flush=True)

    # 2b. the evaluation, worker counts interleaved, each run in a fresh process
    evals: dict[int, list[dict[str, Any] | None]] = {w: [] for w in eval_workers}
    if sim is not None:
        for rep in range(eval_reps):
            order = list(eval_workers) if rep % 2 == 0 else list(eval_workers)[::-1]
            for w in order:
                evals[w].append(
                    in_worker("eval_case", 600, path=str(path), n_subjects=n_subjects, workers=w)
                )
            print(
                f"  evaluation repetition {rep + 1}/{eval_reps} done at "
                f"{time.monotonic() - started:.0f} s",
                flush=True,
            )

    # -- summaries
    goals: list[dict[str, Any]] = []
    update_summary: dict[str, Any] | None = None
    if update:
        med = {k: median(v) for k, v in update["us"].items()}
        base = med["baseline"]
        update_summary = dict(
            n_calls=update["n_calls"],
            n_vote_calls=update["n_vote_calls"],
            us=med,
            times_baseline={k: v / base for k, v in med.items()},
            chunked_max_abs_diff=update["chunked_max_abs_diff"],
            runs=update["us"],
        )
        update_summary["online_step_us"] = {
            f"{'vote ' if v else ''}{m}": med[f"{'vote ' if v else ''}{m} decision"]
            + med[f"{'vote ' if v else ''}{m} partial_fit 1"]
            for m in ("kalda", "adim")
            for v in (False, True)
        }
        for m in ("kalda", "adim"):
            x = med[f"{m} partial_fit 1"] / base
            goals.append(
                dict(
                    goal=f"{m.upper()}.partial_fit, 1 sample per call ≤ {GOAL_PER_CALL_X:g}× "
                    "the baseline rank-one update",
                    value=x,
                    target=GOAL_PER_CALL_X,
                    unit="×",
                    met=bool(x == x and x <= GOAL_PER_CALL_X),
                )
            )
    sim_summary: dict[str, Any] | None = None
    if sim:
        subj = sim["subject_s"]
        sim_summary = dict(
            from_cache=sim_from_cache,
            path=str(path),
            subjects=sim_n,
            workers=sim["workers"],
            wall_s=sim["wall_s"],
            wall_s_per_subject=sim["wall_s"] / sim_n,
            subject_s_median=median(subj),
            subject_s_sum=float(sum(subj)),
            simulated_s_per_subject=REST_S + N_PERIODS * PERIOD_S,
        )
    eval_summary: dict[int, Any] = {}
    for w, runs in evals.items():
        good = [r for r in runs if r]
        wall = median([r["wall_s"] for r in good])
        row: dict[str, Any] = dict(
            workers=w,
            wall_s=wall,
            parent_cpu_s=median([r["parent_cpu_s"] for r in good]),
            configurations=good[0]["configurations"] if good else 0,
            subjects=good[0]["subjects"] if good else 0,
            periods=good[0]["periods"] if good else 0,
            errors=good[0]["errors"] if good else [],
            runs=runs,
        )
        if good and good[0]["config_s"]:
            jobs = good[0]["jobs"]
            per = np.median(np.array([r["config_s"] for r in good]), axis=0)
            by: dict[str, float] = {}
            for (m, v, _g), s in zip(jobs, per.tolist(), strict=True):
                key = f"{'vote ' if v else ''}{m}"
                by[key] = by.get(key, 0.0) + s
            row["by_method_s"] = by
        eval_summary[w] = row
    same_acc = None
    if len(eval_workers) > 1:
        accs = [r["accuracy"] for runs in evals.values() for r in runs if r]
        if len(accs) > 1:
            same_acc = all(
                json.dumps(finite(a), sort_keys=True) == json.dumps(finite(accs[0]), sort_keys=True)
                for a in accs[1:]
            )
        w1, w2 = eval_summary[1]["wall_s"], eval_summary[2]["wall_s"]
        speedup = w1 / w2
        goals.append(
            dict(
                goal=f"evaluate workers=2 ≥ {GOAL_SPEEDUP:g}× faster than workers=1",
                value=speedup,
                target=GOAL_SPEEDUP,
                unit="×",
                met=bool(speedup == speedup and speedup >= GOAL_SPEEDUP),
            )
        )

    # -- print
    print()
    if update_summary:
        s = update_summary
        print(
            f"Per-sample cost, {N_VARS} variables, µs per sample: median of {update_reps} "
            f"interleaved passes over {s['n_calls']} samples ({s['n_vote_calls']} for the votes' "
            f"one-sample calls); models fitted on {N_TRAIN} synthetic rows; × baseline = ÷ "
            f"the baseline row"
        )
        rows = []
        for k, label in UPDATE_ROWS.items():
            rows.append(
                [
                    label.format(n=s["n_calls"]),
                    f"{s['us'][k]:.2f}",
                    f"{s['times_baseline'][k]:.1f}×",
                ]
            )
        print(table(["per sample", "µs", "× baseline"], rows))
        diffs = ", ".join(f"{k.upper()} {v:.1e}" for k, v in s["chunked_max_abs_diff"].items())
        print(f"one call for all samples vs one per sample, max |Δ decision|: {diffs}")
        steps = ", ".join(f"{k} {v:.0f} µs" for k, v in s["online_step_us"].items())
        print(f"online step (decision + partial_fit, 1 sample, once per period): {steps}")
        print()
    if sim_summary:
        s = sim_summary
        where = "from the cache's own record" if s["from_cache"] else "this run"
        print(
            f"Dataset: {s['subjects']} subjects × {N_PERIODS} periods, {POPULATION}, seed {SEED}, "
            f"rest {REST_S:g} s + {N_PERIODS} × {PERIOD_S:g} s = "
            f"{s['simulated_s_per_subject']:g} s simulated per subject, "
            f"simulate_dataset(workers={s['workers']}) ({where}); {s['path']}"
        )
        rows = [
            ["simulation, wall", f"{s['wall_s']:.1f} s"],
            ["simulation, wall per simulated subject", f"{s['wall_s_per_subject']:.2f} s"],
            ["one subject in its process (median)", f"{s['subject_s_median']:.2f} s"],
            [
                "× real time (one subject, one process)",
                f"{s['simulated_s_per_subject'] / s['subject_s_median']:.0f}×",
            ],
        ]
        print(table(["dataset", "value"], rows))
        print()
    if eval_summary:
        first = next(iter(eval_summary.values()))
        print(
            f"Full evaluation: evaluate.evaluate(dataset), {first['configurations']} "
            f"configurations (4 methods × vote/not × 5 groups), leave-one-subject-out over "
            f"{first['subjects']} subjects, {first['periods']} periods; wall s, median of "
            f"{eval_reps}, each run in a fresh process"
        )
        rows = []
        base_wall = eval_summary[eval_workers[0]]["wall_s"]
        for w, s in eval_summary.items():
            n_cfg = s["configurations"] or math.nan
            rows.append(
                [
                    f"workers={w}",
                    f"{s['wall_s']:.1f}",
                    f"{s['wall_s'] / n_cfg:.2f}",
                    f"{base_wall / s['wall_s']:.2f}×",
                    " ".join(f"{r['wall_s']:.1f}" if r else "—" for r in s["runs"]),
                ]
            )
        print(table(["evaluate", "wall s", "s / config", "speed-up", "each run"], rows))
        by = eval_summary[1].get("by_method_s") if 1 in eval_summary else None
        if by:
            print()
            print("Where the time goes (workers=1, summed over the 5 groups):")
            total = sum(by.values())
            rows = [[k, f"{v:.2f}", f"{v / total * 100:.0f} %"] for k, v in by.items()]
            print(table(["method", "s", "share"], rows))
        errs = first["errors"]
        print(f"configurations that failed (error, no accuracy): {len(errs)} of 40")
        by_group: dict[str, int] = {}
        for e in errs:
            g = e.split(":", 1)[0].split()[-1]
            by_group[g] = by_group.get(g, 0) + 1
        for g, k in by_group.items():
            first_err = next(e for e in errs if e.split(":", 1)[0].endswith(" " + g))
            print(f"  {g}: {k} ({first_err.split(':', 1)[1].strip()})")
        if same_acc is not None:
            print(f"same accuracies with every worker count: {same_acc}")
        print()
    for g in goals:
        v = g["value"]
        shown = "n/a" if v != v else (f"{v:.2f}" if g["unit"] == "×" else f"{v:.0f} ") + g["unit"]
        print(f"{'PASS' if g['met'] else 'MISS'}  {g['goal']}: {shown}")
    failed = (
        (update is None) + (sim is None) + sum(r is None for runs in evals.values() for r in runs)
    )
    if failed:
        print(f"({failed} case(s) failed and were left out; see the messages above)")
    wall = time.monotonic() - started
    load_end = [round(x, 2) for x in os.getloadavg()]
    print(
        f"total {wall:.0f} s; load average at start {info['loadavg_at_start']}, "
        f"at end {load_end} ({info['nproc']} CPUs)"
    )

    doc = dict(
        benchmark="estimator",
        date=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        mode="quick" if quick else "full",
        wall_s=round(wall, 1),
        machine=info,
        loadavg_at_end=load_end,
        setup=dict(
            n_vars=N_VARS,
            baseline_p=P_BASELINE,
            update=dict(
                train_rows=N_TRAIN,
                samples=n_calls,
                vote_samples=n_vote_calls,
                repetitions=update_reps,
            ),
            dataset=dict(
                subjects=n_subjects,
                population=POPULATION,
                seed=SEED,
                rest_s=REST_S,
                period_s=PERIOD_S,
                n_periods=N_PERIODS,
                simulate_workers=SIM_WORKERS,
                path=str(path),
            ),
            evaluation=dict(workers=list(eval_workers), repetitions=eval_reps),
        ),
        update=update_summary,
        simulation=sim_summary,
        evaluation={str(k): v for k, v in eval_summary.items()},
        same_accuracies=same_acc,
        goals=goals,
        failed_cases=failed,
    )
    write_json(args.out, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
