"""The estimator contract shared by ctxlog's learners (segmenters, constraints, error detectors,
the failure-risk model): scikit-learn's.

Every learner subclasses :class:`sklearn.base.BaseEstimator` (``get_params`` / ``set_params``,
``repr`` and ``clone`` come from the ``__init__`` signature), stores its constructor arguments
unchanged, sets its learned state (names ending in ``_``) only in ``fit`` or ``from_json``, and
opens every method that needs that state with :func:`check_fitted`, which raises
:class:`NotFittedError`: scikit-learn's own ``NotFittedError`` (so ``except
sklearn.exceptions.NotFittedError`` catches it) and a :class:`ctxlog.errors.ModelError` (so the
CLI reports it in one line with exit code 3 instead of an internal error).
"""

from __future__ import annotations

from collections.abc import Sequence

from sklearn.exceptions import NotFittedError as _SklearnNotFitted
from sklearn.utils.validation import check_is_fitted

from .. import errors


class NotFittedError(errors.NotFittedError, _SklearnNotFitted):
    """A learner was used before ``fit`` (or built without its learned state)."""


def check_fitted(estimator: object, attributes: Sequence[str] | None = None) -> None:
    """Raise :class:`NotFittedError` naming ``estimator`` unless it holds every learned
    ``attributes`` (default: its ``_state`` names, else any attribute ending in ``_``)."""
    names = attributes if attributes is not None else getattr(estimator, "_state", None) or None
    try:
        check_is_fitted(estimator, list(names) if names else None)
    except _SklearnNotFitted:
        raise NotFittedError(f"{type(estimator).__name__} is not fitted: call fit() first, or load it "
                             "from a model file") from None


__all__ = ["NotFittedError", "check_fitted"]
