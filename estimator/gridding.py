"""Distance bins: samples at positions along the track averaged into bins of
one grid step (the anti-alias of the time-to-distance resampling), chunk by
chunk (:class:`Gridder`, batch and streaming) or prepared once for many
value sets (:class:`BinMap`, calibration); and plain sampling onto a grid."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def to_grid(track_m: np.ndarray, values: np.ndarray, grid_m: np.ndarray) -> np.ndarray:
    """Sample ``values`` known at positions ``track_m`` (monotonic, either way) on ``grid_m``."""
    if track_m[-1] < track_m[0]:
        track_m, values = track_m[::-1], values[::-1]
    return np.interp(grid_m, track_m, values, left=np.nan, right=np.nan)


class Binner:
    """Average samples into distance bins centred on d0 + k step, chunk by chunk.

    ``push`` returns the bins completed so far (a bin is complete when a
    sample beyond it arrives); empty bins between two filled ones take the
    previous bin's values (the train moved more than a bin per sample).
    """

    def __init__(self, d0: float, step: float, n_rows: int) -> None:
        self.d0, self.step, self.n_rows = d0, step, n_rows
        self.cur: int | None = None
        self.sum = np.zeros(n_rows)
        self.cnt = 0
        self.bad = False
        self.last: np.ndarray | None = None

    def push(self, pos: np.ndarray, rows: np.ndarray, bad: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
        """pos (n,) non-decreasing, rows (n_rows, n), bad (n,) -> (first index, means (n_rows, m), bad (m,))."""
        if pos.size == 0:
            return (self.cur or 0), np.zeros((self.n_rows, 0)), np.zeros(0, bool)
        idx = np.floor((pos - self.d0) / self.step + 0.5).astype(np.int64)
        if self.cur is None:
            self.cur = int(idx[0])
        idx = np.maximum(idx, self.cur)
        first = self.cur
        last_complete = int(idx[-1]) - 1  # bins up to here are complete after this chunk
        m = last_complete - first + 1
        if m <= 0:
            self.sum += rows.sum(axis=1)
            self.cnt += pos.size
            self.bad |= bool(bad.any())
            return first, np.zeros((self.n_rows, 0)), np.zeros(0, bool)
        rel = idx - first
        done = rel < m
        sums = np.zeros((self.n_rows, m))
        for r in range(self.n_rows):
            sums[r] = np.bincount(rel[done], weights=rows[r, done], minlength=m)
        cnt = np.bincount(rel[done], minlength=m).astype(np.float64)
        badc = np.bincount(rel[done], weights=bad[done].astype(np.float64), minlength=m) > 0
        sums[:, 0] += self.sum
        cnt[0] += self.cnt
        badc[0] |= self.bad
        means = np.empty_like(sums)
        have = cnt > 0
        means[:, have] = sums[:, have] / cnt[have]
        if not have.all():  # hold the previous bin through empty ones
            prev = self.last if self.last is not None else means[:, np.argmax(have)]
            for i in np.flatnonzero(~have):
                means[:, i] = means[:, i - 1] if i > 0 else prev
        self.last = means[:, -1].copy()
        rest = ~done
        self.sum = rows[:, rest].sum(axis=1)
        self.cnt = int(rest.sum())
        self.bad = bool(bad[rest].any())
        self.cur = last_complete + 1
        return first, means, badc

    def flush(self) -> tuple[int, np.ndarray, np.ndarray]:
        """The last, partial bin (if any samples are in it)."""
        if self.cur is None or self.cnt == 0:
            return (self.cur or 0), np.zeros((self.n_rows, 0)), np.zeros(0, bool)
        out = (self.sum / self.cnt)[:, None]
        first = self.cur
        self.cur += 1
        self.cnt = 0
        self.sum = np.zeros(self.n_rows)
        return first, out, np.array([self.bad])


class Gridder:
    """One binner per model output (each at its own position along the bogie);
    emits the mean of the outputs on the grid indices all of them have reached.

    Rows per output: [level, time, speed]."""

    def __init__(self, n_out: int, d0: float, step: float) -> None:
        self.binners = [Binner(d0, step, 3) for _ in range(n_out)]
        self.pending: list[tuple[int, np.ndarray, np.ndarray]] = [
            (0, np.zeros((3, 0)), np.zeros(0, bool))
        ] * n_out
        self.next: int | None = None

    def _add(self, i: int, first: int, vals: np.ndarray, bad: np.ndarray) -> None:
        f0, v0, b0 = self.pending[i]
        if v0.shape[1] == 0:
            self.pending[i] = (first, vals, bad)
        else:
            self.pending[i] = (f0, np.hstack([v0, vals]), np.concatenate([b0, bad]))

    def _emit(self) -> tuple[int, np.ndarray, np.ndarray]:
        starts = [p[0] for p in self.pending]
        ends = [p[0] + p[1].shape[1] for p in self.pending]
        if any(p[1].shape[1] == 0 for p in self.pending):
            return 0, np.zeros((3, 0)), np.zeros(0, bool)
        lo = max(starts) if self.next is None else self.next
        hi = min(ends)
        if hi <= lo:
            return lo, np.zeros((3, 0)), np.zeros(0, bool)
        acc = np.zeros((3, hi - lo))
        bad = np.zeros(hi - lo, bool)
        for i, (f0, v, b) in enumerate(self.pending):
            acc += v[:, lo - f0 : hi - f0]
            bad |= b[lo - f0 : hi - f0]
            self.pending[i] = (hi, v[:, hi - f0 :], b[hi - f0 :])
        self.next = hi
        return lo, acc / len(self.pending), bad

    def push(
        self, pos: list[np.ndarray], rows: list[np.ndarray], bad: np.ndarray
    ) -> tuple[int, np.ndarray, np.ndarray]:
        for i, bn in enumerate(self.binners):
            self._add(i, *bn.push(pos[i], rows[i], bad))
        return self._emit()

    def flush(self) -> tuple[int, np.ndarray, np.ndarray]:
        for i, bn in enumerate(self.binners):
            self._add(i, *bn.flush())
        return self._emit()


@dataclass(frozen=True)
class BinMap:
    """The batch gridding (:class:`Gridder` on whole arrays) prepared once for
    fixed sample positions, to grid many value sets fast (calibration).

    Each output's samples are averaged into bins centred on d0 + k step (empty
    bins hold the previous one), then the outputs are averaged on the bins
    all of them cover: bins ``k0 .. k0 + n - 1``."""

    k0: int
    n: int
    rel: tuple[np.ndarray, ...]  # per output: each sample's bin, from that output's first
    counts: tuple[np.ndarray, ...]
    take: tuple[np.ndarray, ...]  # per output: the bin each common bin takes its mean from

    @classmethod
    def of(cls, pos: list[np.ndarray], d0: float, step: float) -> BinMap:
        """``pos``: per output, the positions (n,) of its samples, non-decreasing."""
        firsts, rels, counts, srcs = [], [], [], []
        for p in pos:
            idx = np.floor((p - d0) / step + 0.5).astype(np.int64)
            idx = np.maximum(idx, idx[0])
            rel = idx - idx[0]
            cnt = np.bincount(rel)
            have = cnt > 0
            firsts.append(int(idx[0]))
            rels.append(rel)
            counts.append(np.maximum(cnt, 1).astype(np.float64))
            srcs.append(np.maximum.accumulate(np.where(have, np.arange(cnt.size), 0)))
        lo = max(firsts)
        hi = min(f + c.size for f, c in zip(firsts, counts, strict=True))
        n = max(hi - lo, 0)
        take = tuple(src[lo - f : lo - f + n] for f, src in zip(firsts, srcs, strict=True))
        return cls(lo, n, tuple(rels), tuple(counts), take)

    def means(self, values: list[np.ndarray]) -> np.ndarray:
        """The gridded mean (n,) of the outputs' ``values`` (each (n_samples,))."""
        acc = np.zeros(self.n)
        for rel, cnt, take, v in zip(self.rel, self.counts, self.take, values, strict=True):
            acc += (np.bincount(rel, weights=v, minlength=cnt.size) / cnt)[take]
        return acc / len(values)
