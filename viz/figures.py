"""Static report figures (PNG): profile overlay, scatter, spectra."""

from __future__ import annotations

from pathlib import Path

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
        ax.plot(chainage_m[sel], reference_mm[sel], lw=0.8, label="measured (optical TG)", color="#2868dc")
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


def spectra(
    path: Path,
    step_m: float,
    reference_mm: np.ndarray,
    estimate_mm: np.ndarray,
    band_m: tuple[float, float],
    title: str = "",
    band_name: str = "band",
) -> Path:
    """Amplitude spectra against wavelength (the paper's Figure 7, in distance)."""
    ok = np.isfinite(reference_mm) & np.isfinite(estimate_mm)
    fig, ax = plt.subplots(figsize=(8, 4))
    for values, label, colour in (
        (reference_mm, "measured", "#2868dc"),
        (estimate_mm, "estimated", "#e65a1e"),
    ):
        v = np.where(ok, values, 0.0)
        amp = np.abs(np.fft.rfft(v)) * 2 / max(ok.sum(), 1)
        k = np.fft.rfftfreq(v.size, d=step_m)
        sel = (k >= 1 / (band_m[1] * 2)) & (k <= 1 / (band_m[0] / 2))
        ax.plot(1 / k[sel], amp[sel], lw=0.8, label=label, color=colour)
    ax.axvspan(
        band_m[0], band_m[1], color="#ddd", alpha=0.5, label=f"{band_name} {band_m[0]:g}-{band_m[1]:g} m"
    )
    ax.set_xscale("log")
    ticks = [
        t for t in (1, 1.5, 2, 3, 5, 7, 10, 15, 25, 40, 70, 100, 150) if band_m[0] / 2 <= t <= band_m[1] * 2
    ]
    ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_title(title or "Amplitude spectra")
    ax.set_xlabel("wavelength [m]")
    ax.set_ylabel("amplitude [mm]")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    return _save(fig, path)


def report_figures(
    folder: Path,
    run_name: str,
    band_name: str,
    band_m: tuple[float, float],
    step_m: float,
    chainage_m: np.ndarray,
    reference_mm: np.ndarray,
    aligned_mm: np.ndarray,
    r: float,
    rmse_mm: float,
) -> list[Path]:
    """The report's three figures of a run in ``folder`` (made if absent):
    profile.png, scatter.png, spectra.png; ``aligned_mm`` is the estimate
    already shifted by the comparison's lag."""
    folder.mkdir(exist_ok=True)
    title = f"{run_name}: {band_name}, R = {r:.3f}, RMSE = {rmse_mm:.2f} mm"
    return [
        profile_overlay(folder / "profile.png", chainage_m, reference_mm, aligned_mm, title),
        scatter(folder / "scatter.png", reference_mm, aligned_mm, r, title=f"{run_name}, {band_name}:"),
        spectra(
            folder / "spectra.png",
            step_m,
            reference_mm,
            aligned_mm,
            band_m,
            title=f"{run_name}: amplitude spectra, measured vs estimated",
            band_name=band_name,
        ),
    ]
