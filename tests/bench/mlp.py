"""The study's other estimators: MLP training time, and one online step of each.

Run with ``.venv/bin/python tests/bench/mlp.py [--quick] [--out FILE]`` (``make bench``).

1. **Training time of the Levenberg–Marquardt MLP** (``MLP()``: 30 tanh units,
   MATLAB's 60/20/20 split and damping schedule) on the real exergame table (23 people
   × 4 levels; the paper's 7 features and all 97, z-scored per subject) and on a
   simulated 28-subject set (``mimics simulate-dataset``, all 33 variables, binary),
   beside baselines fitted on the same rows in the same run: our LDA (closed form),
   scikit-learn's ``MLPClassifier`` with the same 30 tanh units trained by L-BFGS and
   by Adam (its default), and ``scipy.optimize.least_squares(method="trf")`` on the same
   network and loss from the same initial weights (the library route to LM-like
   training). Each fit is timed ``reps`` times, the variants interleaved, and the
   median reported, with epochs (or iterations) and the training accuracy.
2. **One online step** (one row, as the estimator service does once per period):
   ``decision_function`` of ``pca-lda``, ``pca-kalda`` and ``mlp`` and ``partial_fit``
   of ``pca-kalda``, beside the same step of the plain LDA/KALDA on the same 33
   variables (the baseline). Medians of many calls, interleaved.

Nothing is asserted; the figures go to the table printed and the JSON.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

import common  # noqa: E402,F401  (caps BLAS at one thread before numpy loads)

# isort: split
import numpy as np  # noqa: E402

from tests.bench.benchlib import machine, median, table, write_json  # noqa: E402

GDD = REPO / "tests" / "data" / "gdd_exergame"
SEED = 7


def _real(name: str) -> tuple[np.ndarray, np.ndarray]:
    from services.state_estimator.table import read_table

    exclude = ("LABEL_HL",) if name == "features_all.csv" else ()
    t = read_table(GDD / name, subject_column="SubjectID", label_column="LABEL",
                   exclude=exclude, normalise="subject")  # fmt: skip
    ok = np.isfinite(t.X).all(axis=1)
    return t.X[ok], t.y[ok]


def _simulated(subjects: int) -> tuple[np.ndarray, np.ndarray]:
    from services.offline.simulate_dataset import simulate_dataset

    ds = simulate_dataset(subjects, "healthy", seed=SEED, workers=2, rest_s=120.0,
                          period_s=120.0, n_periods=6)  # fmt: skip
    X, y = ds.X, ds.y
    ok = np.isfinite(X).all(axis=1)
    return X[ok], y[ok]


def _scipy_trf(X: np.ndarray, y: np.ndarray) -> Any:
    """The same network and SSE, trained by scipy's trust-region least squares from the
    weights our MLP starts from; returns (nfev, training accuracy)."""
    from scipy.optimize import least_squares

    from services.state_estimator.mlp import Network, nguyen_widrow

    classes, yi = np.unique(y, return_inverse=True)
    Z = (X - X.mean(0)) / np.where(X.std(0) > 1e-12, X.std(0), 1.0)
    T = np.eye(len(classes))[yi]
    net = Network(Z.shape[1], 30, len(classes))
    w0 = nguyen_widrow(Z, 30, len(classes), np.random.default_rng(0))

    def fun(w: np.ndarray) -> np.ndarray:
        return net.residuals(w, Z, T)

    def jac(w: np.ndarray) -> np.ndarray:
        return net.jacobian(w, Z)

    res = least_squares(fun, w0, jac=jac, method="trf", max_nfev=200)
    acc = float(np.mean(np.argmax(net.outputs(res.x, Z), axis=1) == yi))
    return res.nfev, acc


def training(sets: dict[str, tuple[np.ndarray, np.ndarray]], reps: int) -> list[dict[str, Any]]:
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.neural_network import MLPClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    from services.state_estimator.methods import make

    rows: list[dict[str, Any]] = []
    for name, (X, y) in sets.items():
        k = len(set(y.tolist()))

        def ours(X: np.ndarray = X, y: np.ndarray = y, k: int = k) -> tuple[str, float]:
            m = make("mlp", n_classes=k).fit(X, y)
            return f"{m.n_epochs_} epochs ({m.stop_reason_})", float(np.mean(m.predict(X) == y))

        def lda(X: np.ndarray = X, y: np.ndarray = y, k: int = k) -> tuple[str, float]:
            m = make("lda", n_classes=k).fit(X, y)
            return "closed form", float(np.mean(m.predict(X) == y))

        def sk(solver: str, X: np.ndarray = X, y: np.ndarray = y) -> Any:
            def run() -> tuple[str, float]:
                est = MLPClassifier((30,), activation="tanh", solver=solver, max_iter=1000,
                                    early_stopping=solver == "adam", random_state=0)  # fmt: skip
                m = make_pipeline(StandardScaler(), est)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", ConvergenceWarning)
                    m.fit(X, y)
                return f"{est.n_iter_} iterations", float(np.mean(m.predict(X) == y))

            return run

        def trf(X: np.ndarray = X, y: np.ndarray = y) -> tuple[str, float]:
            nfev, acc = _scipy_trf(X, y)
            return f"{nfev} evaluations", acc

        fns = {"ours: MLP, Levenberg–Marquardt": ours, "our LDA (baseline)": lda,
               "sklearn MLP, L-BFGS": sk("lbfgs"), "sklearn MLP, Adam": sk("adam"),
               "scipy least_squares trf, same net": trf}  # fmt: skip
        times: dict[str, list[float]] = {f: [] for f in fns}
        info: dict[str, tuple[str, float]] = {}
        for rep in range(reps):
            order = list(fns)[rep % len(fns):] + list(fns)[: rep % len(fns)]
            for f in order:
                t0 = time.perf_counter()
                info[f] = fns[f]()
                times[f].append(time.perf_counter() - t0)
        base = median(times["our LDA (baseline)"])
        for f in fns:
            rows.append({"set": name, "rows": len(y), "features": X.shape[1], "classes": k,
                         "fit": f, "median_s": median(times[f]),
                         "x_lda": median(times[f]) / base, "work": info[f][0],
                         "train_acc": info[f][1]})  # fmt: skip
        print(f"  training on {name}: done", flush=True)
    return rows


def online(X: np.ndarray, y: np.ndarray, calls: int) -> list[dict[str, Any]]:
    import copy

    from services.state_estimator.methods import make

    fitted = {m: make(m).fit(X, y) for m in ("lda", "kalda", "pca-lda", "pca-kalda", "mlp")}
    rows = [X[i : i + 1] for i in range(min(calls, len(X)))]
    labels = [y[i : i + 1] for i in range(len(rows))]
    pc = time.perf_counter_ns

    def decision(m: str) -> Any:
        df = fitted[m].decision_function

        def run() -> float:
            t0 = pc()
            for x in rows:
                df(x)
            return (pc() - t0) / len(rows) / 1e3

        return run

    def update(m: str) -> Any:
        def run() -> float:
            model = copy.deepcopy(fitted[m])
            pf = model.partial_fit
            t0 = pc()
            for x, lab in zip(rows, labels, strict=True):
                pf(x, lab)
            return (pc() - t0) / len(rows) / 1e3

        return run

    fns = {f"{m} decision": decision(m) for m in fitted}
    fns |= {f"{m} partial_fit": update(m) for m in ("kalda", "pca-kalda")}
    us: dict[str, list[float]] = {f: [] for f in fns}
    for rep in range(7):
        order = list(fns)[rep % len(fns):] + list(fns)[: rep % len(fns)]
        for f in order:
            us[f].append(fns[f]())
    base = {"decision": median(us["lda decision"]), "partial_fit": median(us["kalda partial_fit"])}
    return [{"step": f, "median_us": median(us[f]),
             "x_baseline": median(us[f]) / base[f.split()[-1]],
             "baseline": "lda decision" if f.endswith("decision") else "kalda partial_fit"}
            for f in fns]  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="6 simulated subjects, 3 repetitions")
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    tic = time.perf_counter()
    n_sim = 6 if args.quick else 28
    print(f"simulating {n_sim} subjects (6 periods of 2 min each) …", flush=True)
    sim = _simulated(n_sim)
    sets = {"real, paper's 7 features": _real("selected_7.csv"),
            "real, all 97 features": _real("features_all.csv"),
            f"simulated, {n_sim} subjects, 33 variables": sim}  # fmt: skip
    train = training(sets, 3 if args.quick else 5)
    steps = online(*sim, 50 if args.quick else 200)
    head = ["set", "rows×features", "fit", "median", "× our LDA", "work", "train acc"]
    print(table(head, [[r["set"], f"{r['rows']}×{r['features']}", r["fit"],
                        f"{r['median_s']:.3f} s", f"{r['x_lda']:.0f}", r["work"],
                        f"{r['train_acc']:.2f}"] for r in train]))  # fmt: skip
    print()
    print(table(["one online step (33 variables)", "median", "× baseline", "baseline"],
                [[r["step"], f"{r['median_us']:.1f} µs", f"{r['x_baseline']:.1f}", r["baseline"]]
                 for r in steps]))  # fmt: skip
    print(f"\n{time.perf_counter() - tic:.0f} s in all")
    if args.out:
        write_json(args.out, {"machine": machine(("numpy", "scipy", "scikit-learn")),
                              "training": train, "online": steps})  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
