"""One-hidden-layer perceptron trained with Levenberg–Marquardt (MATLAB ``trainlm``).

numpy + scipy.linalg (Cholesky); no scikit-learn.

Definitions
-----------
Inputs
    ``z = (x − mean_) / scale_``. With ``standardise=True`` (default) ``mean_`` and
    ``scale_`` are the mean and SD of each column of the ``X`` given to ``fit``
    (an SD below 1e-12 counts as 1), computed before the split, as MATLAB computes its
    input processing settings on all the data given to ``train``. This plays the part
    of MATLAB's ``mapminmax`` (a per-input linear map to a common scale, so that one
    weight initialisation suits every input), with mean/SD in place of min/max;
    ``standardise=False`` keeps ``mean_ = 0``, ``scale_ = 1``.
Network
    ``h = tanh(z W1 + b1)`` (``W1_``: (p, hidden), ``b1_``: (hidden,)) and
    ``o = h W2 + b2`` (``W2_``: (hidden, K), ``b2_``: (K,)), one *linear* output per
    class, ``K = len(classes_) ≥ 2`` (two outputs for two classes, as MATLAB's
    one-hot targets have). ``predict`` gives ``classes_[argmax o]`` (first on a tie).
Loss
    The sum of squared errors on one-hot targets, ``E(w) = Σᵣ Σₖ (oᵣₖ − tᵣₖ)² = eᵀe``
    over the training rows, ``w`` all weights as one vector ``[W1, b1, W2, b2]``
    (row-major), ``e`` the residuals ordered row by row (``e[r·K + k]``). This is
    what ``trainlm`` minimises (its ``mse`` is E divided by a constant), and the form
    Levenberg–Marquardt needs: LM is a least-squares method. Hence linear outputs,
    not softmax + cross-entropy.
Probabilities and decision
    With one-hot targets the least-squares outputs estimate the class posteriors,
    and they sum to 1: the targets of every row sum to 1 and the output layer has
    biases, so at a stationary point of the output weights ``Σₖ oₖ = 1`` (near 1 after
    an early stop). ``predict_proba`` = ``max(o, 0)`` renormalised to sum 1 (a row whose
    outputs are all ≤ 0 gets the softmax of ``o``); it keeps the argmax of ``o``. The
    softmax of ``o`` was not chosen: outputs that lie in [0, 1] would come out near
    uniform (a perfect one-hot row of 4 becomes 0.47/0.18/0.18/0.18).
    ``decision_function``: for two classes ``o₁ − o₀`` (1-D; ``> 0`` ⇔ ``classes_[1]``
    is predicted; 0 gives ``classes_[0]``), for more classes ``o`` itself, (n, K).
Jacobian (analytic, all rows at once)
    ``∂oᵣₖ/∂W2[j, k'] = hᵣⱼ δₖₖ'``, ``∂oᵣₖ/∂b2[k'] = δₖₖ'``,
    ``∂oᵣₖ/∂b1[j] = W2[j, k] (1 − hᵣⱼ²)``, ``∂oᵣₖ/∂W1[i, j] = W2[j, k] (1 − hᵣⱼ²) zᵣᵢ``;
    ``J`` has shape (rows·K, n_params).
LM update
    ``g = Jᵀe`` (half the gradient of E), ``(JᵀJ + μI) Δw = −g`` solved by Cholesky
    (no inverse), trial weights ``w + Δw``.
Damping schedule (MATLAB ``trainlm``)
    μ starts at ``mu`` (0.001). Within an epoch, a trial that lowers the training
    E is taken and ``μ ← max(μ·mu_dec, 1e-20)`` (``mu_dec = 0.1``; 1e-20 is MATLAB's
    floor); a trial that does not (or whose system is not positive definite) is
    retried with ``μ ← μ·mu_inc`` (``mu_inc = 10``) while ``μ ≤ mu_max``. An epoch
    whose trials all failed leaves ``w`` unchanged.
Stopping rules, checked before each epoch in MATLAB's order
    ``"goal"``: ``E ≤ 0``; ``"max_epochs"``: ``max_epochs`` (1000) epochs done;
    ``"min_grad"``: ``‖g‖ < 1e-7`` (MATLAB's ``min_grad``, on the same ``Jᵀe``);
    ``"mu_max"``: ``μ > mu_max`` (1e10); ``"max_fail"``: ``max_fail`` (6)
    consecutive epochs whose validation E was not below the best so far (an exact
    tie counts as a failure here; ``trainlm`` counts it as neither). The weights
    returned are those of the epoch (0 = the initial weights) with the lowest
    validation E, whatever the stop; without a validation part, the last ones (LM only
    takes steps that lower E).
Split (inside ``fit``, MATLAB's ``divideParam`` 0.6/0.2/0.2)
    Seeded by ``random_state``, stratified: in each class, ``round(n_c ·
    validation_fraction)`` random rows are validation, ``round(n_c · test_fraction)``
    test, the rest (at least one) training. The test rows are never used to fit;
    their accuracy is ``test_score_`` (NaN without a test part), the validation
    rows only decide the stop. With fewer than ``MIN_SPLIT_ROWS`` (10) rows nothing
    is held out. The two fractions are independent: ``validation_fraction=0``
    removes the early stop (training runs to one of the other rules),
    ``test_fraction=0`` the test part; both 0 trains on every row.
Initial weights (MATLAB's ``initnw``)
    Hidden layer by Nguyen–Widrow for tanh: unit directions uniform on the sphere,
    magnitude ``0.7·hidden^(1/p)``, biases spread evenly over ``[−1, 1]`` times that
    magnitude (sign of the first weight), scaled to tanh's active range [−2, 2] and
    mapped from each input's training range ``[min z, max z]`` to [−1, 1] (a
    constant input gets weight 0 and does not count in ``p``). Output layer (linear,
    no finite active range): uniform in [−1, 1], as ``initnw`` falls back to
    ``rands``. All from ``numpy.random.default_rng(random_state)``, after the split.

Accuracy on the real table
    Leave-one-subject-out on ``selected_7.csv`` (23 subjects × 4 levels, z-scored per
    subject; ``tests/unit/test_mlp.py``): ``MLP(hidden=10, test_fraction=0)`` 0.768
    (3 seeds) beside scikit-learn's ``MLPClassifier((10,), tanh, lbfgs)`` 0.764. The
    study's full default (hidden=30, 60/20/20) scores 0.596 (5 seeds): 364 weights on
    53 training rows; prefer a small ``hidden`` and, when an outer cross-validation
    tests the model, ``test_fraction=0``.

Why our own LM and not ``scipy.optimize.least_squares``
-------------------------------------------------------
``method="lm"`` (MINPACK's ``lmder``) has no validation stop: it runs to its own
tolerances, so an early stop would mean restarting it one iteration at a time, which
throws its state away; and its damping is an adaptive trust radius, not MATLAB's μ
schedule, so it would not reproduce ``trainlm`` either. ``method="trf"`` has the same
limits. Both are also slower per iteration at this size. Measured on the real table
``tests/data/gdd_exergame/selected_7.csv`` (92 rows, 7 per-subject z-scored inputs, 4
classes; hidden=30: 364 weights, 368 residuals), from the same Nguyen–Widrow start
(``random_state=0``), on every row, no validation, the same analytic Jacobian for all;
CPU time, best of 5, one BLAS thread:

    ours, to min_grad                      0.23 s   E = 4.2e-17   54 epochs
    scipy "lm", default tolerances         1.49 s   E = 1.1e-27   35 Jacobians, 53 f
    scipy "trf", default tolerances        1.18 s   E = 6.5e-18   45 Jacobians, 61 f
    ``MLP()`` (60/20/20 split)             0.02 s   9 epochs, weights of epoch 6

All three memorise the 92 rows (364 weights): ours stops at ‖Jᵀe‖ < 1e-7 where MINPACK
goes on to 1e-27; about 4 ms per epoch against MINPACK's ~40 ms per Jacobian. ``trf``
was not slower than ``lm`` here, but 5 times slower than ours. A 11–30–4 net (484
weights) on 100 rows × 4 outputs fits in 0.04–0.2 s CPU.

Threads: at this size one BLAS thread is faster than two; on a loaded 2-core machine
OpenBLAS's default threads made the same fits 10–60 times slower (wall). This module
changes no global state; importing ``common`` (which every service, command and test
does before numpy) sets ``OPENBLAS_NUM_THREADS=1`` unless the environment says
otherwise (``common/__init__.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg import LinAlgError, cho_factor, cho_solve

from services.state_estimator.shrinkage import check_X

__all__ = [
    "GOAL",
    "MIN_GRAD",
    "MIN_SPLIT_ROWS",
    "MLP",
    "MU_FLOOR",
    "STOP_REASONS",
    "LMResult",
    "Network",
    "levenberg_marquardt",
    "nguyen_widrow",
]

GOAL: float = 0.0  #: stop when the training SSE is ≤ this (MATLAB ``goal``)
MIN_GRAD: float = 1e-7  #: stop when ‖Jᵀe‖ < this (MATLAB ``min_grad``)
MU_FLOOR: float = 1e-20  #: μ never goes below this after a decrease (as in ``trainlm``)
MIN_SPLIT_ROWS: int = 10  #: fewer rows than this: no validation or test part

STOP_REASONS = ("goal", "max_epochs", "min_grad", "mu_max", "max_fail")


# ---- the generic Levenberg–Marquardt core -------------------------------------------------


@dataclass(frozen=True)
class LMResult:
    """What :func:`levenberg_marquardt` returns.

    ``w``: the weights kept (best validation epoch, else the last); ``sse`` their
    training SSE and ``val_sse`` their validation SSE (NaN without validation);
    ``best_epoch`` the epoch they come from (0 = start); ``n_epochs`` epochs run;
    ``stop_reason`` one of ``STOP_REASONS``; ``mu`` the final μ. The trace, one entry
    per trial step: ``mu_tried`` (the μ used), ``accepted`` (it lowered the SSE),
    ``trial_epoch`` (the 1-based epoch it belongs to); per epoch 0..n_epochs:
    ``sse_history``, ``val_history``.
    """

    w: np.ndarray
    sse: float
    val_sse: float
    best_epoch: int
    n_epochs: int
    stop_reason: str
    mu: float
    mu_tried: np.ndarray
    accepted: np.ndarray
    trial_epoch: np.ndarray
    sse_history: np.ndarray
    val_history: np.ndarray


def levenberg_marquardt(
    fun: Callable[[np.ndarray], np.ndarray],
    jac: Callable[[np.ndarray], np.ndarray],
    w0: np.ndarray,
    *,
    mu: float = 1e-3,
    mu_dec: float = 0.1,
    mu_inc: float = 10.0,
    mu_max: float = 1e10,
    max_epochs: int = 1000,
    max_fail: int = 6,
    min_grad: float = MIN_GRAD,
    goal: float = GOAL,
    validation: Callable[[np.ndarray], float] | None = None,
    callback: Callable[[int, np.ndarray, float, float], None] | None = None,
) -> LMResult:
    """Minimise ``‖fun(w)‖²`` from ``w0`` by LM with MATLAB's schedule (module docstring).

    ``fun(w)`` returns the residual vector ``e`` (m,), ``jac(w)`` its Jacobian (m, n).
    ``validation(w)``, if given, returns the validation error used for the early stop
    and the choice of the returned weights. ``callback(epoch, w, sse, val)`` is called
    after every epoch (and once for epoch 0) with the current weights.
    """
    if not (mu > 0 and 0 < mu_dec < 1 < mu_inc and mu_max > 0):
        raise ValueError(
            f"need mu > 0, 0 < mu_dec < 1 < mu_inc, mu_max > 0; got mu={mu}, "
            f"mu_dec={mu_dec}, mu_inc={mu_inc}, mu_max={mu_max}"
        )
    if max_epochs < 0 or max_fail < 1:
        raise ValueError(f"need max_epochs ≥ 0, max_fail ≥ 1; got {max_epochs}, {max_fail}")
    w = np.array(w0, dtype=np.float64)
    e = fun(w)
    sse = float(e @ e)
    J = jac(w)
    g = J.T @ e
    A = J.T @ J
    diag = np.diag_indices_from(A)
    val = float(validation(w)) if validation is not None else math.nan
    best = (w.copy(), sse, val, 0)
    val_fail = 0
    epoch = 0
    mus: list[float] = []
    acc: list[bool] = []
    trial_epoch: list[int] = []
    sse_hist = [sse]
    val_hist = [val]
    if callback is not None:
        callback(0, w, sse, val)
    while True:
        if sse <= goal:
            reason = "goal"
        elif epoch >= max_epochs:
            reason = "max_epochs"
        elif float(np.linalg.norm(g)) < min_grad:
            reason = "min_grad"
        elif mu > mu_max:
            reason = "mu_max"
        elif validation is not None and val_fail >= max_fail:
            reason = "max_fail"
        else:
            reason = ""
        if reason:
            break
        epoch += 1
        while mu <= mu_max:
            M = A.copy()
            M[diag] += mu
            mus.append(mu)
            trial_epoch.append(epoch)
            try:
                dw = -cho_solve(cho_factor(M, check_finite=False), g, check_finite=False)
            except LinAlgError:
                ok = False
            else:
                w2 = w + dw
                e2 = fun(w2)
                sse2 = float(e2 @ e2)
                ok = sse2 < sse  # False for NaN
            acc.append(ok)
            if ok:
                w, e, sse = w2, e2, sse2
                mu = max(mu * mu_dec, MU_FLOOR)
                J = jac(w)
                g = J.T @ e
                A = J.T @ J
                break
            mu *= mu_inc
        if validation is not None:
            val = float(validation(w))
            if val < best[2]:
                best = (w.copy(), sse, val, epoch)
                val_fail = 0
            else:
                val_fail += 1
        else:
            best = (w.copy(), sse, val, epoch)
        sse_hist.append(sse)
        val_hist.append(val)
        if callback is not None:
            callback(epoch, w, sse, val)
    return LMResult(
        w=best[0],
        sse=best[1],
        val_sse=best[2],
        best_epoch=best[3],
        n_epochs=epoch,
        stop_reason=reason,
        mu=float(mu),
        mu_tried=np.array(mus, dtype=np.float64),
        accepted=np.array(acc, dtype=bool),
        trial_epoch=np.array(trial_epoch, dtype=np.intp),
        sse_history=np.array(sse_hist),
        val_history=np.array(val_hist),
    )


# ---- the network ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Network:
    """Shape of a ``n_in``–``hidden``–``n_out`` tanh/linear net and its maths on a flat ``w``."""

    n_in: int
    hidden: int
    n_out: int

    @property
    def n_params(self) -> int:
        return (self.n_in + 1) * self.hidden + (self.hidden + 1) * self.n_out

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(W1, b1, W2, b2)`` as views of ``w``."""
        p, h, k = self.n_in, self.hidden, self.n_out
        i1 = p * h
        i2 = i1 + h
        i3 = i2 + h * k
        return w[:i1].reshape(p, h), w[i1:i2], w[i2:i3].reshape(h, k), w[i3:]

    @staticmethod
    def pack(W1: np.ndarray, b1: np.ndarray, W2: np.ndarray, b2: np.ndarray) -> np.ndarray:
        return np.concatenate([np.ravel(W1), np.ravel(b1), np.ravel(W2), np.ravel(b2)])

    def hidden_outputs(self, w: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(H, O)``: hidden activations (n, hidden) and outputs (n, n_out)."""
        W1, b1, W2, b2 = self.unpack(w)
        H = np.tanh(Z @ W1 + b1)
        return H, H @ W2 + b2

    def outputs(self, w: np.ndarray, Z: np.ndarray) -> np.ndarray:
        return self.hidden_outputs(w, Z)[1]

    def residuals(self, w: np.ndarray, Z: np.ndarray, T: np.ndarray) -> np.ndarray:
        """``e = (O − T)`` raveled row by row, shape (n·n_out,)."""
        return (self.outputs(w, Z) - T).ravel()

    def jacobian(self, w: np.ndarray, Z: np.ndarray) -> np.ndarray:
        """``∂e/∂w``, shape (n·n_out, n_params), rows ordered as :meth:`residuals`."""
        n = len(Z)
        p, h, k = self.n_in, self.hidden, self.n_out
        W2 = self.unpack(w)[2]
        H, _ = self.hidden_outputs(w, Z)
        # A[r, k, j] = ∂o_rk / ∂(net input of hidden unit j) = W2[j, k] (1 − h_rj²)
        A = (1.0 - H * H)[:, None, :] * W2.T[None, :, :]
        J = np.zeros((n, k, self.n_params))
        J[:, :, : p * h] = (Z[:, None, :, None] * A[:, :, None, :]).reshape(n, k, p * h)
        J[:, :, p * h : (p + 1) * h] = A
        eye = np.eye(k)
        J[:, :, (p + 1) * h : (p + 1) * h + h * k] = (
            H[:, None, :, None] * eye[None, :, None, :]
        ).reshape(n, k, h * k)
        J[:, :, (p + 1) * h + h * k :] = eye
        return J.reshape(n * k, self.n_params)


def nguyen_widrow(Z: np.ndarray, hidden: int, n_out: int, rng: np.random.Generator) -> np.ndarray:
    """MATLAB ``initnw`` weights for a tanh hidden layer and a linear output (flat ``w``).

    ``Z``: the training inputs, whose per-column range ``[min, max]`` is mapped to
    [−1, 1]; a constant column gets zero weights and does not count in ``p``.
    """
    P = Z.shape[1]
    net = Network(P, hidden, n_out)
    lo = Z.min(axis=0) if len(Z) else np.zeros(P)
    hi = Z.max(axis=0) if len(Z) else np.zeros(P)
    var = np.flatnonzero(hi > lo)
    p = len(var)
    W = np.zeros((hidden, P))  # MATLAB's layout: one row per hidden unit
    b = np.zeros(hidden)
    if p:
        mag = 0.7 * hidden ** (1.0 / p)
        d = rng.standard_normal((hidden, p))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        w = mag * d
        if hidden > 1:
            b = mag * np.linspace(-1.0, 1.0, hidden) * np.sign(w[:, 0])
        w, b = 2.0 * w, 2.0 * b  # net inputs from [−1, 1] to tanh's active range [−2, 2]
        x = 2.0 / (hi[var] - lo[var])  # inputs from [lo, hi] to [−1, 1]
        y = 1.0 - hi[var] * x
        b = w @ y + b
        W[:, var] = w * x[None, :]
    W2 = rng.uniform(-1.0, 1.0, (hidden, n_out))
    b2 = rng.uniform(-1.0, 1.0, n_out)
    return net.pack(W.T, b, W2, b2)


# ---- the classifier ------------------------------------------------------------------------


def _split(
    yi: np.ndarray, n_classes: int, val_frac: float, test_frac: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stratified random (train, validation, test) row indices (module docstring)."""
    n = len(yi)
    if n < MIN_SPLIT_ROWS or (val_frac == 0 and test_frac == 0):
        return np.arange(n), np.arange(0), np.arange(0)
    parts: tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]] = ([], [], [])
    for c in range(n_classes):
        rows = rng.permutation(np.flatnonzero(yi == c))
        nc = len(rows)
        nv = round(nc * val_frac)
        nt = round(nc * test_frac)
        while nv + nt >= nc and nv + nt > 0:  # keep at least one training row
            if nt >= nv:
                nt -= 1
            else:
                nv -= 1
        parts[1].append(rows[:nv])
        parts[2].append(rows[nv : nv + nt])
        parts[0].append(rows[nv + nt :])
    tr, va, te = (np.sort(np.concatenate(p)).astype(np.intp) for p in parts)
    return tr, va, te


class MLP:
    """Tanh/linear one-hidden-layer perceptron trained by Levenberg–Marquardt on SSE.

    Fitted: ``classes_``, ``n_features_in_``, ``mean_``, ``scale_``, ``W1_`` (p, hidden),
    ``b1_``, ``W2_`` (hidden, K), ``b2_``, ``n_epochs_``, ``best_epoch_``,
    ``stop_reason_`` (str), ``train_sse_``, ``val_sse_`` (NaN without validation),
    ``mu_`` (final μ), ``test_score_`` (held-out accuracy, NaN without a test part).
    All arrays or scalars, so the model saver can store them.
    """

    def __init__(
        self,
        hidden: int = 30,
        mu: float = 1e-3,
        mu_dec: float = 0.1,
        mu_inc: float = 10.0,
        mu_max: float = 1e10,
        max_epochs: int = 1000,
        max_fail: int = 6,
        validation_fraction: float = 0.2,
        test_fraction: float = 0.2,
        random_state: int | None = 0,
        standardise: bool = True,
    ) -> None:
        self.hidden = hidden
        self.mu = mu
        self.mu_dec = mu_dec
        self.mu_inc = mu_inc
        self.mu_max = mu_max
        self.max_epochs = max_epochs
        self.max_fail = max_fail
        self.validation_fraction = validation_fraction
        self.test_fraction = test_fraction
        self.random_state = random_state
        self.standardise = standardise

    def _check_params(self) -> None:
        if not (isinstance(self.hidden, int | np.integer) and self.hidden >= 1):
            raise ValueError(f"hidden must be an integer ≥ 1, got {self.hidden!r}")
        vf, tf = self.validation_fraction, self.test_fraction
        if not (0 <= vf < 1 and 0 <= tf < 1 and vf + tf < 1):
            raise ValueError(
                "validation_fraction and test_fraction must be in [0, 1) with a sum below 1, "
                f"got {vf!r} and {tf!r}"
            )

    def fit(self, X: np.ndarray, y: np.ndarray) -> MLP:
        self._check_params()
        X = check_X(X)
        y = np.asarray(y)
        if y.ndim != 1 or len(y) != len(X):
            raise ValueError(
                f"y must be 1-D with one label per row of X ({len(X)}), got shape {y.shape}"
            )
        classes, yi = np.unique(y, return_inverse=True)
        if len(classes) < 2:
            raise ValueError(f"MLP needs at least 2 classes in y, got {len(classes)}")
        K = len(classes)
        rng = np.random.default_rng(self.random_state)
        if self.standardise:
            mean = X.mean(axis=0)
            sd = X.std(axis=0)
            scale = np.where(sd < 1e-12, 1.0, sd)
        else:
            mean, scale = np.zeros(X.shape[1]), np.ones(X.shape[1])
        Z = (X - mean) / scale
        T = np.eye(K)[yi]
        tr, va, te = _split(yi, K, self.validation_fraction, self.test_fraction, rng)
        net = Network(X.shape[1], int(self.hidden), K)
        w0 = nguyen_widrow(Z[tr], net.hidden, K, rng)
        Ztr, Ttr = Z[tr], T[tr]
        validation = None
        if len(va):
            Zva, Tva = Z[va], T[va]

            def validation(w: np.ndarray) -> float:
                r = net.residuals(w, Zva, Tva)
                return float(r @ r)

        res = levenberg_marquardt(
            lambda w: net.residuals(w, Ztr, Ttr),
            lambda w: net.jacobian(w, Ztr),
            w0,
            mu=self.mu,
            mu_dec=self.mu_dec,
            mu_inc=self.mu_inc,
            mu_max=self.mu_max,
            max_epochs=self.max_epochs,
            max_fail=self.max_fail,
            validation=validation,
        )
        W1, b1, W2, b2 = (a.copy() for a in net.unpack(res.w))
        self.classes_ = classes
        self.n_features_in_ = int(X.shape[1])
        self.mean_ = mean
        self.scale_ = scale
        self.W1_, self.b1_, self.W2_, self.b2_ = W1, b1, W2, b2
        self.n_epochs_ = int(res.n_epochs)
        self.best_epoch_ = int(res.best_epoch)
        self.stop_reason_ = res.stop_reason
        self.train_sse_ = float(res.sse)
        self.val_sse_ = float(res.val_sse)
        self.mu_ = float(res.mu)
        if len(te):
            pred = np.argmax(net.outputs(res.w, Z[te]), axis=1)
            self.test_score_ = float(np.mean(pred == yi[te]))
        else:
            self.test_score_ = math.nan
        return self

    def _outputs(self, X: np.ndarray) -> np.ndarray:
        X = check_X(X, self.n_features_in_)
        Z = (X - self.mean_) / self.scale_
        return np.tanh(Z @ self.W1_ + self.b1_) @ self.W2_ + self.b2_

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        out = self._outputs(X)
        return out[:, 1] - out[:, 0] if out.shape[1] == 2 else out

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        out = self._outputs(X)
        P = np.maximum(out, 0.0)
        s = P.sum(axis=1, keepdims=True)
        dead = s[:, 0] <= 0
        if dead.any():
            E = np.exp(out[dead] - out[dead].max(axis=1, keepdims=True))
            P[dead] = E
            s[dead] = E.sum(axis=1, keepdims=True)
        return P / s

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.classes_[np.argmax(self._outputs(X), axis=1)]

    def score(self, X: np.ndarray, y: np.ndarray) -> float:
        y = np.asarray(y)
        pred = self.predict(X)
        if y.shape != pred.shape:
            raise ValueError(f"y must have one label per row of X ({len(pred)}), got {y.shape}")
        return float(np.mean(pred == y))
