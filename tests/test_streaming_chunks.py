"""Both streams (causal and held-back) refuse a stream whose speed channel comes and goes."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.lookahead import LookaheadEstimator
from estimator.models.coach10 import Coach10Params
from estimator.profile import EstimateConfig, Geometry
from estimator.streaming import StreamingEstimator
from schemas.errors import ParameterError

FS = 1000.0


def _chunk(i0: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    i = np.arange(i0, i0 + n)
    t = (i * 1e9 / FS).astype(np.int64)
    d = 40.0 * i / FS
    return t, np.full((4, n), 55e3), d, np.full(n, 40.0)


@pytest.mark.parametrize("stream", [StreamingEstimator, LookaheadEstimator])
def test_a_speed_channel_that_comes_and_goes_is_refused(stream: type) -> None:
    st = stream(Coach10Params(), Geometry(), EstimateConfig(line_hz=None), FS)
    t, f, d, v = _chunk(0, 500)
    st.push(t[:0], f[:, :0], d[:0], None)  # an empty chunk says nothing about the channel
    st.push(t, f, d, v)
    t, f, d, v = _chunk(500, 500)
    with pytest.raises(ParameterError, match="speed_mps given in some chunks and None in others"):
        st.push(t, f, d, None)
