"""TGNG against scikit-learn's estimator checks: those that apply pass; the others are listed
with the reason they do not apply."""

import warnings

import pytest

from tgng.learner import TGNG

estimator_checks = pytest.importorskip("sklearn.utils.estimator_checks")

#: Checks that do not apply to a streaming sensorimotor learner, and why.
NOT_APPLICABLE = {
    # The paper's names: fit(sensors, motors, resets), not fit(X, y).
    "check_fit_score_takes_y": "the second argument is the motor stream, named `motors`",
    "check_n_features_in_after_fitting": "the message names the readings 'sensor dimension', "
    "not 'X has N features'",
    # A stream may be learned in batches of any size, the empty batch included (the service
    # validates parameters with one); sklearn wants empty data refused.
    "check_estimators_empty_data_messages": "an empty batch is a valid no-op in a stream",
    # Object arrays: sklearn expects arrays of Python objects holding numbers to be converted;
    # the learner refuses anything but numeric arrays, with its own message.
    "check_dtype_object": "object arrays are refused, not converted",
    # Pipelines need sklearn's BaseEstimator internals; the library does not depend on sklearn.
    "check_pipeline_consistency": "needs sklearn.base.BaseEstimator (not a dependency)",
}


def _results():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return estimator_checks.check_estimator(TGNG(), on_fail=None)


def test_every_applicable_scikit_learn_check_passes():
    results = _results()
    names = {r["check_name"] for r in results}
    assert set(NOT_APPLICABLE) <= names  # the list names real checks
    failed = {
        r["check_name"]: repr(r["exception"])[:300]
        for r in results
        if r["status"] == "failed" and r["check_name"] not in NOT_APPLICABLE
    }
    assert failed == {}
    passed = [r for r in results if r["status"] == "passed"]
    assert len(passed) >= 30
