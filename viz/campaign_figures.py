"""A campaign report's figures when it has many runs (more than
:data:`MANY_RUNS`): one line per run would bury every run under the others,
so the runs are pooled and drawn as distributions: the median across runs
with its 25-75 % and 10-90 % bands, and, beneath, how many runs each point
pools.  Same inputs as the per-run figures of :mod:`viz.figures`
(R by speed bin, section SD, Welch spectra); nothing here is estimated,
the runs' own figures are only gathered.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from viz.figures import SectionSD, _figure, _margins, _save, wavelength_axes

if TYPE_CHECKING:
    from matplotlib.axes import Axes

MANY_RUNS = 8  # more runs than this: pooled figures (the run colours repeat after 8)
MEASURED, ESTIMATED = "#2868dc", "#e65a1e"


def _pooled(keys: list[np.ndarray], values: list[np.ndarray]) -> tuple[np.ndarray, list[np.ndarray]]:
    """(sorted distinct keys, the finite values of every run at each key)."""
    k = np.concatenate(keys) if keys else np.zeros(0)
    v = np.concatenate(values) if values else np.zeros(0)
    ok = np.isfinite(k) & np.isfinite(v)
    k, v = np.round(k[ok], 6), v[ok]
    order = np.argsort(k, kind="stable")
    k, v = k[order], v[order]
    at, starts = np.unique(k, return_index=True)
    return at, np.split(v, starts[1:]) if at.size else []


def _percentiles(groups: list[np.ndarray]) -> np.ndarray:
    """(5, k): the 10, 25, 50, 75, 90 % points of each group."""
    if not groups:
        return np.zeros((5, 0))
    return np.array([np.percentile(g, [10, 25, 50, 75, 90]) for g in groups]).T


def _band(ax: Axes, x: np.ndarray, p: np.ndarray, colour: str, label: str, marker: str = "o") -> None:
    ax.fill_between(x, p[0], p[4], color=colour, alpha=0.15, lw=0, label=f"{label}: 10-90 % of runs")
    ax.fill_between(x, p[1], p[3], color=colour, alpha=0.3, lw=0, label=f"{label}: 25-75 %")
    ax.plot(x, p[2], marker=marker or None, ls="-", color=colour, lw=1.6, ms=4, label=f"{label}: median")


def _over_sections(start: np.ndarray, width: float, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each section's values held from its start to its end, a break after a section
    its successor does not touch: x shape (3k,), values (5, 3k)."""
    x = np.column_stack([start, start + width, start + width]).ravel()
    v = np.repeat(p, 3, axis=1)
    touches = np.r_[start[1:] <= start[:-1] + width * 1.001, False]
    v[:, 2::3] = np.where(touches, v[:, 2::3], np.nan)
    return x, v


def _counts(ax: Axes, x: np.ndarray, n: np.ndarray, width: float, what: str) -> None:
    ax.bar(x, n, width=width, color="#999", lw=0)
    ax.set_ylabel(f"runs per\n{what}", fontsize=8)
    ax.set_ylim(0, max(int(n.max()) if n.size else 1, 1) * 1.15)
    ax.tick_params(labelsize=8)
    ax.grid(alpha=0.3, axis="y")


def r_vs_speed_bands(path: Path, items: list[tuple[str, Any, float | None]], title: str = "") -> Path:
    """R against speed over many runs: per speed bin, the distribution of the
    runs' R in that bin; ``items``: (run id, :class:`estimator.analysis.SpeedBins`,
    the run's overall R), as :func:`viz.figures.r_vs_speed`."""
    fig = _figure(8, 5.6)
    _margins(fig, 0.85, 0.15, 0.55, 0.35, hspace=0.08)
    ax, axn = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3.2, 1]})
    at, groups = _pooled([b.speed_kmh for _, b, _ in items], [b.r for _, b, _ in items])
    p = _percentiles(groups)
    # every run's bins, faint: where the runs are, without a line each
    xs = np.concatenate([b.speed_kmh for _, b, _ in items]) if items else np.zeros(0)
    ys = np.concatenate([b.r for _, b, _ in items]) if items else np.zeros(0)
    ax.scatter(xs, ys, s=6, color="#444", alpha=0.25, lw=0, label="a run's bin")
    if at.size:
        _band(ax, at, p, ESTIMATED, "R")
    overall = np.array([r for _, _, r in items if r is not None and np.isfinite(r)], dtype=np.float64)
    if overall.size:
        q = np.percentile(overall, [10, 50, 90])
        ax.axhline(
            q[1],
            color="#333",
            ls=":",
            lw=1,
            label=f"overall R: median {q[1]:.3f} (10-90 %: {q[0]:.3f}-{q[2]:.3f})",
        )
    ax.set_ylabel("Pearson R, estimated vs measured")
    lo = np.nanmin(ys) if ys.size and np.isfinite(ys).any() else 0.0
    ax.set_ylim(max(0.0, np.floor((lo - 0.05) * 10) / 10), 1.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7.5, loc="lower right")
    width = float(items[0][1].bin_kmh) if items else 5.0
    _counts(axn, at, np.array([g.size for g in groups]), 0.8 * width, "bin")
    axn.set_xlabel("train speed [km/h]")
    ax.set_title(title or f"R against speed, {len(items)} runs pooled per {width:g} km/h bin")
    return _save(fig, path)


def section_sd_bands(path: Path, items: list[tuple[str, SectionSD]], title: str = "") -> Path:
    """Section SD along the line over many runs: per 200 m section, the
    distribution over the runs that cover it, estimated and measured."""
    fig = _figure(11, 5.4)
    _margins(fig, 0.85, 0.15, 0.55, 0.35, hspace=0.08)
    ax, axn = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3.2, 1]})
    mids = [(s.start_m + s.end_m) / 2 for _, s in items]
    at, est = _pooled(mids, [s.estimate_sd_mm for _, s in items])
    with_ref = [
        (m, s.reference_sd_mm) for m, (_, s) in zip(mids, items, strict=True) if s.reference_sd_mm is not None
    ]
    at_r, ref = _pooled([m for m, _ in with_ref], [r for _, r in with_ref])
    width = (
        float(np.median(items[0][1].end_m - items[0][1].start_m))
        if items and items[0][1].start_m.size
        else 200.0
    )
    if at_r.size:
        _band(
            ax, *_over_sections(at_r - width / 2, width, _percentiles(ref)), MEASURED, "optical reference", ""
        )
    if at.size:
        _band(ax, *_over_sections(at - width / 2, width, _percentiles(est)), ESTIMATED, "estimated", "")
    ax.set_ylabel("SD of longitudinal level [mm]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7.5, ncol=2, loc="best")
    _counts(axn, at, np.array([g.size for g in est]), 0.9 * width, "section")
    axn.set_xlabel("chainage [m] (sections of 200 m, aligned to multiples of 200 m; runs pooled by chainage)")
    ax.set_title(title or f"Track quality per 200 m section, {len(items)} runs")
    return _save(fig, path)


def spectra_bands(
    path: Path,
    items: list[tuple[str, Any]],
    band_m: tuple[float, float],
    band_name: str = "D1",
    title: str = "",
) -> Path:
    """Welch PSDs of measured vs estimated over many runs: the median and
    10-90 % band across runs at each wavelength (each run's PSD taken at the
    first run's wavelengths, log-log interpolated where its grid differs);
    ``items``: (run id, :class:`estimator.analysis.WelchSpectra`)."""
    fig = _figure(8, 4.8)
    _margins(fig, 0.85, 0.2, 0.55, 0.35)
    ax = fig.subplots()
    lo, hi = band_m[0] / 2, band_m[1] * 2
    grid = items[0][1].wavelength_m
    grid = grid[(grid >= lo) & (grid <= hi)]
    for colour, name, field in (
        (MEASURED, "measured (optical TG)", "reference_psd"),
        (ESTIMATED, "estimated (IWS)", "estimate_psd"),
    ):
        rows = []
        for _, s in items:
            w, v = s.wavelength_m, getattr(s, field)
            ok = (w > 0) & (v > 0)
            order = np.argsort(w[ok])
            rows.append(np.exp(np.interp(np.log(grid), np.log(w[ok][order]), np.log(v[ok][order]))))
        p = np.percentile(np.array(rows), [10, 25, 50, 75, 90], axis=0)
        ax.fill_between(grid, p[0], p[4], color=colour, alpha=0.15, lw=0, label=f"{name}: 10-90 % of runs")
        ax.plot(grid, p[2], color=colour, lw=1.4, label=f"{name}: median")
    ax.axvspan(
        band_m[0], band_m[1], color="#ddd", alpha=0.5, label=f"{band_name} {band_m[0]:g}-{band_m[1]:g} m"
    )
    wavelength_axes(ax, lo, hi)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7.5, loc="lower left")
    ax.set_title(title or f"Spectra of measured vs estimated level, {len(items)} runs (Welch-averaged)")
    return _save(fig, path)
