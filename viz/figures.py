"""Static report figures (PNG): profile overlay, scatter, Welch spectra, R against speed, section SD."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402

from schemas.atomic import atomic_file  # noqa: E402


def _save(fig: plt.Figure, path: Path) -> Path:
    try:
        with atomic_file(path, suffix=path.suffix) as tmp:
            fig.savefig(tmp, dpi=110, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path


def profile_overlay(
    path: Path,
    chainage_m: np.ndarray,
    reference_mm: np.ndarray,
    estimate_mm: np.ndarray,
    title: str,
    window_m: float = 600.0,
) -> Path:
    """Measured vs estimated over the whole run and a zoomed window."""
    fig, axes = plt.subplots(2, 1, figsize=(11, 7))
    fig.subplots_adjust(hspace=0.4)
    for ax, sel in ((axes[0], slice(None)), (axes[1], None)):
        if sel is None:
            ok = np.flatnonzero(np.isfinite(reference_mm) & np.isfinite(estimate_mm))
            mid = chainage_m[ok[ok.size // 2]] if ok.size else chainage_m[chainage_m.size // 2]
            sel = (chainage_m >= mid - window_m / 2) & (chainage_m <= mid + window_m / 2)
        if np.isfinite(reference_mm).any():
            ax.plot(
                chainage_m[sel], reference_mm[sel], lw=0.8, label="measured (optical TG)", color="#2868dc"
            )
        ax.plot(
            chainage_m[sel], estimate_mm[sel], lw=0.8, label="estimated (IWS)", color="#e65a1e", alpha=0.85
        )
        ax.set_xlabel("chainage [m]")
        ax.set_ylabel("longitudinal level [mm]")
        ax.grid(alpha=0.3)
    axes[0].set_title(title)
    axes[1].set_title(f"zoom: {window_m:.0f} m around the middle of the run", fontsize=9)
    axes[0].legend(loc="upper right")
    return _save(fig, path)


def scatter(path: Path, reference_mm: np.ndarray, estimate_mm: np.ndarray, r: float, title: str = "") -> Path:
    ok = np.isfinite(reference_mm) & np.isfinite(estimate_mm)
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(reference_mm[ok], estimate_mm[ok], ",", alpha=0.4, color="#444")
    lim = np.nanmax(np.abs(reference_mm[ok])) * 1.1 if ok.any() else 1
    ax.plot([-lim, lim], [-lim, lim], color="#e65a1e", lw=1)
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_xlabel("measured [mm]")
    ax.set_ylabel("estimated [mm]")
    ax.set_title(f"{title}  R = {r:.3f}".strip())
    ax.grid(alpha=0.3)
    return _save(fig, path)


# --------------------------------------------------------------------------- report figures

_RUN_COLOURS = ("#e65a1e", "#2a9d4b", "#8e44ad", "#c0392b", "#d4a017", "#16a2b8", "#7f5539", "#555555")


def run_colour(i: int) -> str:
    return _RUN_COLOURS[i % len(_RUN_COLOURS)]


def spectra_welch(
    path: Path,
    items: list[tuple[str, Any]],
    band_m: tuple[float, float],
    band_name: str = "D1",
    title: str = "",
) -> Path:
    """Welch PSDs of measured vs estimated by wavelength, one panel per run
    (the paper's Figure 7); ``items``: (run id, :class:`estimator.analysis.WelchSpectra`)."""
    n = len(items)
    cols = min(n, 3)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols + 0.6, 3.6 * rows), squeeze=False)
    lo, hi = band_m[0] / 2, band_m[1] * 2
    for ax, (run_id, s) in zip(axes.flat, items, strict=False):
        sel = (s.wavelength_m >= lo) & (s.wavelength_m <= hi)
        ax.plot(
            s.wavelength_m[sel], s.reference_psd[sel], lw=1.2, color="#2868dc", label="measured (optical TG)"
        )
        ax.plot(s.wavelength_m[sel], s.estimate_psd[sel], lw=1.2, color="#e65a1e", label="estimated (IWS)")
        ax.axvspan(
            band_m[0], band_m[1], color="#ddd", alpha=0.5, label=f"{band_name} {band_m[0]:g}-{band_m[1]:g} m"
        )
        ax.set_xscale("log")
        ax.set_yscale("log")
        ticks = [t for t in (1.5, 2, 3, 5, 7, 10, 15, 25, 40, 50) if lo <= t <= hi]
        ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlim(hi, lo)  # long wavelengths left, as frequency increases to the right
        ax.set_xlabel("wavelength [m]")
        ax.set_ylabel("PSD [mm² m]")
        ax.set_title(f"{run_id}: Welch, {s.segments} × {s.segment_m:g} m segments", fontsize=9)
        ax.grid(alpha=0.3, which="major")
        ax.grid(alpha=0.12, which="minor", axis="x")
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=8, loc="lower left")
    fig.suptitle(title or "Spectra of measured vs estimated level (Welch-averaged)")
    fig.tight_layout()
    return _save(fig, path)


def r_vs_speed(path: Path, items: list[tuple[str, Any, float | None]], title: str = "") -> Path:
    """R against speed, binned by speed within each run (the paper's Figure 9);
    ``items``: (run id, :class:`estimator.analysis.SpeedBins`, the run's overall R)."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, (run_id, b, r_all) in enumerate(items):
        c = run_colour(i)
        if b.speed_kmh.size:
            ax.plot(b.speed_kmh, b.r, "o-", color=c, label=f"{run_id}, per {b.bin_kmh:g} km/h bin", ms=5)
            for v, r, n in zip(b.speed_kmh, b.r, b.n_samples, strict=True):
                ax.annotate(
                    f"{n * 0.25 / 1000:.1f} km",
                    (v, r),
                    fontsize=7,
                    xytext=(-12, 7),
                    textcoords="offset points",
                    color=c,
                )
        if r_all is not None and b.speed_kmh.size:
            ax.hlines(r_all, b.speed_kmh.min() - 3, b.speed_kmh.max() + 3, colors=c, linestyles=":", lw=1)
    ax.set_xlabel("train speed [km/h]")
    ax.set_ylabel("Pearson R, estimated vs measured")
    rs = [float(r) for _, b, _ in items for r in b.r]
    ax.set_ylim(max(0.0, np.floor((min(rs) - 0.05) * 10) / 10) if rs else 0.0, 1.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(title or "R against speed (dotted: the run's overall R)")
    return _save(fig, path)


def section_sd(path: Path, items: list[tuple[str, Any]], title: str = "") -> Path:
    """Section SD along the line: each run's estimate (solid) beside the optical
    reference's (dashed); ``items``: (run id, :class:`estimator.sections.Sections`)."""
    fig, ax = plt.subplots(figsize=(11, 4.2))
    for i, (run_id, s) in enumerate(items):
        c = run_colour(i)
        xs = np.column_stack([s.chainage_start_m, s.chainage_end_m]).ravel()
        ax.plot(xs, np.repeat(s.estimate.sd_mm, 2), color=c, lw=1.6, label=f"{run_id}: estimated")
        if s.reference is not None:
            ref = np.repeat(s.reference.sd_mm, 2)
            ax.plot(xs, ref, color=c, lw=1.2, ls="--", label=f"{run_id}: optical reference")
    ax.set_xlabel("chainage [m] (sections of 200 m, aligned to multiples of 200 m)")
    ax.set_ylabel("SD of longitudinal level [mm]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=min(2 * len(items), 6), loc="upper center", bbox_to_anchor=(0.5, -0.16))
    ax.set_title(title or "Track quality per 200 m section")
    return _save(fig, path)
