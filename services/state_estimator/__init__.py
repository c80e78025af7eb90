"""State estimator: is the task too easy or too hard for this subject right now?

Modules (pure cores unless said otherwise):

- ``lda.py`` ``LDA``, ``qda.py`` ``QDA``, ``kalda.py`` ``KALDA``, ``adim.py`` ``ADIM``:
  binary classifiers in the scikit-learn shape (``fit(X, y)`` returns self,
  ``predict``, ``decision_function`` > 0 means ``classes_[1]``; KALDA and ADIM add
  ``partial_fit(X, y)``); ``shrinkage.py`` regularised covariances;
  ``multiclass.py`` one-vs-rest and pairwise voting for three classes;
  ``fusion.py`` ``WeightedVote``: one univariate classifier per variable, weights
  ``max(0, 2·acc − 1)``.
- ``variables.py``: the 33 variables of a period (5 performance, 20
  psychophysiological relative to rest, 8 haptic) and the five input groups.
- ``dataset.py``: datasets (npz, no pickle) and the rows of recorded sessions
  (simulated datasets: :mod:`services.offline.simulate_dataset`).
- ``verdict.py``: the hold-or-step rule of the ``ada`` controller.
- ``methods.py``: method names to estimators, npz models; ``settings.py``: the
  service's settings and the packaged model, without the shell.
- ``evaluate.py``: leave-one-subject-out evaluation and the study's tables.
- ``service.py``: the online shell.
"""
