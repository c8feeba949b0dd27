"""The band-pass lobe filter of isolated defects is the same whether each
exceedance is compared with every kept one or only with those within the
separation distance (what keeps the report's cost n log n in the run's length)."""

from __future__ import annotations

import numpy as np

from estimator import defects


def _quadratic(found: list, within_m: float, ratio: float) -> list:
    kept: list = []
    for f in sorted(found, key=lambda t: -t[0]):
        if not any(defects._is_lobe_of(f, g, within_m, ratio) for g in kept):
            kept.append(f)
    return kept


def test_lobes_dropped_by_neighbours_only_equal_the_all_pairs_rule() -> None:
    rng = np.random.default_rng(11)
    for n, length_m in ((0, 100.0), (1, 100.0), (50, 200.0), (3000, 30_000.0), (3000, 2_000.0)):
        x = np.sort(rng.uniform(0, length_m, n))
        amp = rng.gamma(2.0, 1.5, n)
        sign = rng.choice([-1.0, 1.0], n)
        found = [
            (float(a), float(xx), float(xx) - 1, float(xx) + 1, float(s))
            for a, xx, s in zip(amp, x, sign, strict=True)
        ]
        found += found[:3]  # equal entries, as a flat-topped exceedance can give
        for within, ratio in ((12.5, 0.65), (0.0, 0.65), (1e6, 0.9)):
            assert defects._drop_lobes(found, within, ratio) == _quadratic(found, within, ratio)
