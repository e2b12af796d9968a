"""socc's estimator protocol without scikit-learn, the thread runs, the compile notice."""

import io

import numpy as np
import pytest
from numba import njit

from socc._compile_notice import NOTICE, install
from socc._params import Params, clone
from socc._threads import for_runs
from socc.detect import Detector


class Inner(Params):
    def __init__(self, level=1.0):
        self.level = level


class Outer(Params):
    def __init__(self, inner=None, name="x", weights=None):
        self.inner = inner
        self.name = name
        self.weights = weights


def test_params_protocol_and_clone():
    outer = Outer(inner=Inner(2.0), weights=[1, 2])
    assert outer.get_params(deep=False) == {"inner": outer.inner, "name": "x", "weights": [1, 2]}
    assert outer.get_params()["inner__level"] == 2.0
    outer.set_params(name="y", inner__level=3.0)
    assert outer.name == "y" and outer.inner.level == 3.0
    with pytest.raises(ValueError, match="invalid parameter 'nam'"):
        outer.set_params(nam=1)
    copy = clone(outer)
    assert copy is not outer and copy.inner is not outer.inner and copy.weights is not outer.weights
    assert copy.get_params(deep=True) == {**outer.get_params(deep=True), "inner": copy.inner}
    assert repr(Outer(name="z")) == "Outer(name='z')" and repr(Inner()) == "Inner()"


def test_detector_works_with_scikit_learn_clone():
    from sklearn.base import clone as sk_clone

    detector = Detector(reference_pulses=40)
    copy = sk_clone(detector)
    assert type(copy) is Detector and copy.get_params() == detector.get_params()
    assert "reference_pulses=40" in repr(detector)


@njit(nogil=True)
def _fill(lo, hi, out, value):
    for b in range(lo, hi):
        out[b] = value + b


@njit(nogil=True)
def _fail(lo, hi, out):
    if lo > 0:
        raise ValueError("run failed")


def test_for_runs_covers_every_item_once_and_raises_a_runs_error():
    for n_runs in (1, 2, 3, 7):
        out = np.full(10, -1.0)
        for_runs(_fill, 10, n_runs, out, 5.0)
        assert np.array_equal(out, 5.0 + np.arange(10))
    with pytest.raises(ValueError, match="run failed"):
        for_runs(_fail, 10, 2, np.zeros(10))


def test_compile_notice_once_when_a_socc_kernel_compiles():
    install._done = False
    stream = io.StringIO()
    install(stream)

    def twice(x):
        return 2 * x

    twice.__module__ = "socc.fake_kernels"
    kernel = njit(twice)
    assert kernel(2) == 4 and kernel(2.5) == 5.0     # two compilations, one notice
    assert stream.getvalue() == NOTICE + "\n"
