"""Every estimator of ``methods.METHODS`` against the contract the estimator service,
``mimics train`` and ``mimics evaluate`` rely on (scikit-learn's, narrowed):

- ``__init__`` stores its parameters only (each readable under its own name, nothing
  fitted before ``fit``); ``fit`` returns ``self``; fitted attributes end in ``_``;
- ``predict`` gives labels of ``classes_``; for two classes ``decision_function`` is 1-D
  and ``> 0`` exactly where ``classes_[1]`` is predicted;
- a non-finite input or a row of the wrong width is a ``ValueError``;
- the model file round-trips: the loaded model decides exactly as the fitted one;
- adaptive ones (``partial_fit``) change with an update and return ``self``.
"""

from __future__ import annotations

import inspect
from pathlib import Path

import numpy as np
import pytest

from services.state_estimator.methods import METHODS, load_model, make, save_model

RNG = np.random.default_rng(4)
X = RNG.normal(size=(80, 5))
Y = np.where(X[:, 0] + 0.5 * X[:, 1] + 0.3 * RNG.normal(size=80) > 0, "harder", "easier")


@pytest.mark.parametrize("method", sorted(METHODS))
@pytest.mark.parametrize("vote", [False, True])
def test_the_estimator_contract(method: str, vote: bool, tmp_path: Path) -> None:
    if vote and method == "mlp":
        with pytest.raises(ValueError, match="no weighted vote"):
            make(method, vote=True)
        return
    est = make(method, vote=vote)
    params = inspect.signature(type(est)).parameters
    assert all(hasattr(est, p) for p in params)
    assert not [k for k in vars(est) if k.endswith("_") and not k.startswith("_")]
    assert est.fit(X, Y) is est
    assert list(est.classes_) == ["easier", "harder"]
    pred = est.predict(X)
    assert set(pred.tolist()) <= {"easier", "harder"}
    assert np.mean(pred == Y) > 0.7  # re-substitution, noisy labels: a sanity floor
    d = np.asarray(est.decision_function(X))
    assert d.shape == (len(X),)
    np.testing.assert_array_equal(pred, est.classes_[(d > 0).astype(int)])
    for bad in (np.where(np.arange(5) == 2, np.nan, X[:1]), X[:1, :4]):
        with pytest.raises(ValueError):
            est.predict(bad)
    path = tmp_path / f"{method}.npz"
    save_model(path, est, {"method": method}, variables=[f"v{i}" for i in range(5)])
    loaded = load_model(path).estimator
    np.testing.assert_array_equal(loaded.decision_function(X), d)
    if hasattr(est, "partial_fit"):
        assert loaded.partial_fit(X[:3], Y[:3]) is loaded
        assert not np.array_equal(loaded.decision_function(X), d)


@pytest.mark.parametrize("method", sorted(METHODS))
def test_four_classes(method: str) -> None:
    """Four classes (the study's four states, the table's four levels): every method,
    natively (the MLP) or wrapped pairwise (the binary ones)."""
    y = np.digitize(X[:, 0] + 0.3 * X[:, 1], [-0.7, 0.0, 0.7]).astype(str)
    est = make(method, n_classes=4).fit(X, y)
    assert sorted(est.classes_.tolist()) == ["0", "1", "2", "3"]
    assert np.mean(est.predict(X) == y) > 0.6
