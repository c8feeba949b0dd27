"""The paper's error analysis: residuals, RMSE, Pearson R after the best
longitudinal alignment (METHOD.md, "Error analysis")."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from schemas.errors import ParameterError


@dataclass(frozen=True)
class Comparison:
    """Estimate vs reference on the common valid samples, after the lag.

    lag_m: the estimate was shifted by this much along increasing chainage
    to align it (estimate(x + lag_m) ~ reference(x)).
    """

    r: float
    r2: float
    rmse_mm: float
    mean_abs_residual_mm: float
    mean_residual_mm: float
    lag_m: float
    n_samples: int

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)


def residual_mm(reference_mm: np.ndarray, estimate_mm: np.ndarray) -> np.ndarray:
    """The paper's element-wise residual |reference| - |estimate| (METHOD.md)."""
    return np.abs(reference_mm) - np.abs(estimate_mm)


def shift(values: np.ndarray, lag_samples: int) -> np.ndarray:
    """out[i] = values[i + lag_samples], NaN where that falls outside."""
    out = np.full_like(values, np.nan, dtype=np.float64)
    n = values.size
    if lag_samples >= 0:
        out[: n - lag_samples] = values[lag_samples:]
    else:
        out[-lag_samples:] = values[: n + lag_samples]
    return out


def aligned(chainage_m: np.ndarray, values: np.ndarray, lag_m: float) -> np.ndarray:
    """``values`` (on the increasing grid ``chainage_m``) shifted by ``lag_m``
    along the chainage, as :func:`compare` aligned them: out(x) = values(x + lag_m)."""
    return np.interp(chainage_m + lag_m, chainage_m, values)


def best_lag(reference: np.ndarray, estimate: np.ndarray, max_lag_samples: int) -> int:
    """Lag (samples) in [-max, max] maximising the correlation of the valid pairs."""
    best, best_r = 0, -np.inf
    for lag in range(-max_lag_samples, max_lag_samples + 1):
        e = shift(estimate, lag)
        ok = np.isfinite(reference) & np.isfinite(e)
        if ok.sum() < 10:
            continue
        r = np.corrcoef(reference[ok], e[ok])[0, 1]
        if r > best_r:
            best, best_r = lag, r
    return best


def compare(
    reference_mm: np.ndarray, estimate_mm: np.ndarray, step_m: float, max_lag_m: float = 10.0
) -> Comparison:
    """Compare two profiles on the same grid (shape (n,), NaN = not valid).

    Examples
    --------
    >>> x = np.sin(np.arange(400) * 0.1)
    >>> c = compare(x, 0.5 * x, 0.25, max_lag_m=0)
    >>> round(c.r, 6), round(c.rmse_mm, 4)
    (1.0, 0.3555)
    """
    ref = np.asarray(reference_mm, dtype=np.float64)
    est = np.asarray(estimate_mm, dtype=np.float64)
    if ref.shape != est.shape or ref.ndim != 1:
        raise ParameterError(f"reference {ref.shape} and estimate {est.shape} must be 1-D of equal length")
    max_lag = int(round(max_lag_m / step_m))
    lag = best_lag(ref, est, max_lag) if max_lag > 0 else 0
    e = shift(est, lag)
    ok = np.isfinite(ref) & np.isfinite(e)
    if ok.sum() < 10:
        raise ParameterError(f"only {int(ok.sum())} common valid samples: too few to compare")
    a, b = ref[ok], e[ok]
    r = float(np.corrcoef(a, b)[0, 1])
    res = residual_mm(a, b)
    return Comparison(
        r=r,
        r2=r * r,
        rmse_mm=float(np.sqrt(np.mean((a - b) ** 2))),
        mean_abs_residual_mm=float(np.mean(np.abs(res))),
        mean_residual_mm=float(np.mean(res)),
        lag_m=lag * step_m,
        n_samples=int(ok.sum()),
    )
