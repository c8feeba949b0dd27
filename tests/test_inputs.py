"""estimator.inputs: the in-place, blockwise zero-phase filter is scipy's, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from estimator.inputs import sosfiltfilt_inplace
from estimator.lines import LINE_WIDTH_HZ, notch_sos

FILTERS = {
    "anti-alias (butter 8, 100 Hz at 1 kHz)": scipy.signal.butter(8, 100.0, fs=1000.0, output="sos"),
    "line notch 8.3 Hz": notch_sos(8.3, 1000.0, LINE_WIDTH_HZ),
    "band-pass (butter 2)": scipy.signal.butter(2, [0.01, 0.2], "bandpass", output="sos"),
}


@pytest.mark.parametrize("name", FILTERS)
@pytest.mark.parametrize("n", [61, 1000, 65537])
@pytest.mark.parametrize("block", [13, 4096])
def test_sosfiltfilt_inplace_equals_scipy_bit_for_bit(name: str, n: int, block: int) -> None:
    sos = FILTERS[name]
    x = np.cumsum(np.random.default_rng(n + block).normal(size=n)) * 1e3
    expected = scipy.signal.sosfiltfilt(sos, x)
    y = x.copy()
    out = sosfiltfilt_inplace(sos, y, block)
    assert out is y
    assert np.array_equal(y, expected)


def test_sosfiltfilt_inplace_too_short_raises_like_scipy() -> None:
    sos = FILTERS["anti-alias (butter 8, 100 Hz at 1 kHz)"]
    with pytest.raises(ValueError):
        scipy.signal.sosfiltfilt(sos, np.ones(20))
    with pytest.raises(ValueError):
        sosfiltfilt_inplace(sos, np.ones(20))
