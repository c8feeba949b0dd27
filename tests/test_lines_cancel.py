"""The tracked line cancellation (estimator.lines, issue #11): a line whose
frequency wanders is found in short frames, followed, and subtracted, while
the broadband content at its frequency stays."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from estimator.lines import (
    LINES_MIN_PROMINENCE,
    LineHandling,
    detect_lines,
    remove_tracked_inplace,
    track_lines,
    track_phases,
)
from estimator.profile import EstimateConfig
from schemas.errors import ParameterError

FS = 1000.0


def _wandering(n_s: float = 240.0, seed: int = 1, rel: float = 1.0):
    """Broadband 'track' content (1-20 Hz) and a line whose frequency wanders
    as world B's does (7.5 Hz + 0.3 Hz x a unit random walk below 0.01 Hz:
    ~0.3 Hz in 10 s), its rms ``rel`` x the track's."""
    rng = np.random.default_rng(seed)
    n = int(n_s * FS)
    band = scipy.signal.butter(2, [1.0, 20.0], "bandpass", fs=FS, output="sos")
    track = scipy.signal.sosfilt(band, rng.standard_normal(n)) * 30.0
    lead = int(500 * FS)
    slow = scipy.signal.sosfilt(
        scipy.signal.butter(1, 0.01, fs=FS, output="sos"), rng.standard_normal(n + lead)
    )
    slow = slow[lead:] / np.std(slow[lead:])
    f_inst = 7.5 + 0.3 * slow
    line = rel * np.std(track) * np.sqrt(2) * np.sin(2 * np.pi * np.cumsum(f_inst) / FS)
    return track, line, f_inst


def _in_band(x: np.ndarray) -> np.ndarray:
    sos = scipy.signal.butter(4, [7.0, 8.0], "bandpass", fs=FS, output="sos")
    return scipy.signal.sosfiltfilt(sos, x)


def test_detect_lines_finds_a_line_that_wanders_and_where_it_is() -> None:
    track, line, f_inst = _wandering()
    for a in range(0, track.size - 60_000, 30_000):
        w = slice(a, a + 60_000)
        found = detect_lines(track[w] + line[w], FS)
        assert found, a
        assert found[0].prominence > 2 * LINES_MIN_PROMINENCE
        # the median of the frames' peaks: where the line was most of that minute
        assert abs(found[0].hz - np.median(f_inst[w])) < 0.1
        assert not detect_lines(track[w], FS)  # and nothing in the track alone


def test_cancellation_removes_a_wandering_line_and_keeps_the_track_at_its_frequency() -> None:
    track, line, _ = _wandering()
    x = track + line
    inner = slice(int(20 * FS), int(220 * FS))
    results = {}
    for h in (LineHandling("cancel", 0.3), LineHandling("notch", 0.15), LineHandling("notch", 0.5)):
        found = track_lines(x, FS, handling=h)
        if h.method == "cancel":
            found = track_phases(x, FS, found, h)
        err = remove_tracked_inplace(x.copy(), FS, found, h) - track
        results[h] = (
            np.std(err[inner]) / np.std(line[inner]),  # the line left (and the track taken)
            np.std(_in_band(err)[inner]) / np.std(_in_band(track)[inner]),
        )
    left, band_err = results[LineHandling("cancel", 0.3)]
    assert left < 0.25  # measured 0.17: the line removed to ~3 % of its power
    # in the line's band (7-8 Hz, where the line is 4.5x the track) the error is below
    # the track content there: removing that content whole would leave 1.0; measured 0.72
    assert band_err < 0.8
    # a notch stays where the detector put the line and leaves most of it, a wide one
    # takes the track: measured 0.70 / 2.9 (0.15 Hz) and 0.40 / 1.6 (0.5 Hz)
    for h in (LineHandling("notch", 0.15), LineHandling("notch", 0.5)):
        assert results[h][0] > 1.5 * left and results[h][1] > 1.5 * band_err


def test_cancellation_scales_the_line_tracked_in_the_sum_to_each_input() -> None:
    """Two inputs carry the common line with their own gains (0.6 and 1.4) and
    their own track content: the line tracked in their sum is taken out of
    each by its own share."""
    track, line, _ = _wandering(seed=4, rel=0.7)
    other, _, _ = _wandering(seed=5)
    rows = np.vstack([track + 0.6 * line, 0.8 * other + 1.4 * line])
    truth = np.vstack([track, 0.8 * other])
    h = LineHandling("cancel", 0.3)
    found = track_phases(rows.sum(axis=0), FS, track_lines(rows.sum(axis=0), FS, handling=h), h)
    inner = slice(int(20 * FS), int(220 * FS))
    for j, gain in enumerate((0.6, 1.4)):
        err = remove_tracked_inplace(rows[j].copy(), FS, found, h) - truth[j]
        assert np.std(err[inner]) < 0.3 * gain * np.std(line[inner])  # measured 0.20 and 0.17


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"line_method": "comb"}, "line method"),
        ({"line_width_hz": 0.0}, "line width"),
        ({"line_width_hz": 0.7}, "line width"),
    ],
)
def test_bad_line_handling_is_refused(kw: dict, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        EstimateConfig(**kw)


def test_coach10_takes_the_lines_out_by_default_and_notches_false_turns_it_off() -> None:
    cfg = EstimateConfig()
    assert cfg.use_lines and cfg.line_method == "cancel" and not cfg.use_notches
    assert not EstimateConfig(notches=False).use_lines
    assert EstimateConfig(notches=True, lines=False).use_notches
    assert not EstimateConfig(model="halfcoach3").use_lines  # not measured: off
