"""Static report figures (PNG): profile overlay, scatter, Welch spectra, R against speed, section SD.

Drawn at a bounded cost whatever the run's length: every figure is laid out
once with fixed margins (no ``bbox_inches="tight"`` or ``tight_layout``,
each of which draws the figure a second time), a line of more points than
the axes have pixel columns is decimated to its minimum and maximum per
column (:func:`minmax_decimate`: every peak stays), a scatter of more points
than the axes have pixels is drawn once per occupied pixel, darker where
more points fall (:func:`_pixel_density`), log-axis labels are plain text
(no mathtext parse), and the PNG is compressed at zlib level 1.
matplotlib is imported on the first figure, not with this module.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from schemas.atomic import atomic_file

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

DPI = 110
PNG_COMPRESS_LEVEL = (
    1  # zlib level: 1 encodes several times faster than matplotlib's 6, files ~20-30 % larger
)
COLUMNS_PER_PIXEL = 1  # min/max pairs per pixel column of the axes when a line is decimated

_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _figure(width_in: float, height_in: float) -> Figure:
    """A new figure on the Agg canvas (not through pyplot: nothing global to close)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _margins(fig: Figure, left: float, right: float, bottom: float, top: float, **kw: float) -> None:
    """Fixed margins in inches (what tight layouts measure by drawing the figure once more)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h, **kw)


def _save(fig: Figure, path: Path) -> Path:
    with atomic_file(path, suffix=path.suffix) as tmp:
        fig.savefig(tmp, dpi=DPI, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})
    return path


def mosaic(path: Path, tiles: list[Path | bytes], cols: int = 3) -> Path:
    """The PNG ``tiles`` (files or PNG bytes) side by side, ``cols`` a row, on
    white, as one PNG at ``path``: a campaign figure made of the runs' own
    figures, drawn once each, instead of drawing every run again."""
    import io

    from PIL import Image

    images = [Image.open(t if isinstance(t, Path) else io.BytesIO(t)).convert("RGB") for t in tiles]
    if not images:
        raise ValueError("mosaic of no tile")
    cols = max(1, min(cols, len(images)))
    rows = -(-len(images) // cols)
    w = max(im.width for im in images)
    h = max(im.height for im in images)
    sheet = Image.new("RGB", (w * cols, h * rows), "white")
    for k, im in enumerate(images):
        sheet.paste(im, ((k % cols) * w, (k // cols) * h))
    with atomic_file(path, suffix=path.suffix) as tmp:
        sheet.save(tmp, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
    return path


def png_bytes(draw: Any, *args: Any, **kwargs: Any) -> bytes:
    """What ``draw(path, *args, **kwargs)`` (one of this module's figures) writes, as bytes."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "figure.png"
        draw(out, *args, **kwargs)
        return out.read_bytes()


def _columns(ax: Axes) -> int:
    """Pixel columns of ``ax`` in the saved PNG."""
    return max(1, int(ax.get_window_extent().width))  # the figure's dpi is the PNG's (DPI)


def minmax_decimate(x: np.ndarray, y: np.ndarray, columns: int) -> tuple[np.ndarray, np.ndarray]:
    """``(x, y)`` reduced to at most ``2 * columns`` points: in each of ``columns``
    equal slices of ``x``'s range, the slice's minimum and maximum of ``y`` in the
    order they occur, so a line drawn through them covers the same pixels as the
    whole series at that width (peaks and troughs survive).  Non-finite ``y``
    break the line as before: a slice with one keeps a NaN between its extremes.
    Series of at most ``2 * columns`` points are returned as they are.

    ``x``: shape (n,), increasing; ``y``: shape (n,)."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n = x.size
    if n <= 2 * columns or columns < 1:
        return x, y
    edges = np.linspace(x[0], x[-1], columns + 1)
    col = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, columns - 1)
    starts = np.flatnonzero(np.r_[True, col[1:] != col[:-1]])
    finite = np.isfinite(y)
    lo = np.where(finite, y, np.inf)
    hi = np.where(finite, y, -np.inf)
    i_lo = _arg_reduce(lo, starts, np.minimum)
    i_hi = _arg_reduce(hi, starts, np.maximum)
    gap = np.logical_or.reduceat(~finite, starts)
    first, second = np.minimum(i_lo, i_hi), np.maximum(i_lo, i_hi)
    xs = np.column_stack([x[first], x[first], x[second]]).ravel()
    ys = np.column_stack([y[first], np.where(gap, np.nan, y[first]), y[second]]).ravel()
    keep = np.ones(xs.size, dtype=bool)
    keep[1::3] = gap  # the middle point only where the slice has a gap
    return xs[keep], ys[keep]


def _arg_reduce(v: np.ndarray, starts: np.ndarray, op: Any) -> np.ndarray:
    """Index of the first element equal to ``op.reduceat(v, starts)`` within each slice."""
    ext = op.reduceat(v, starts)
    slice_of = np.repeat(np.arange(starts.size), np.diff(np.r_[starts, v.size]))
    hit = np.flatnonzero(v == ext[slice_of])
    first_hit = np.full(starts.size, -1)
    rev = hit[::-1]
    first_hit[slice_of[rev]] = rev  # later writes win: the first hit of each slice
    return np.where(first_hit < 0, starts, first_hit)  # an all-NaN slice: its first element


def _plain_log_label(value: float, _pos: Any = None) -> str:
    """``10⁻³`` for a power of ten, as plain Unicode text (mathtext costs a parse per label)."""
    if value <= 0:
        return ""
    e = np.log10(value)
    if abs(e - round(e)) > 1e-9:
        return ""
    return "10" + str(int(round(e))).translate(_SUPERSCRIPT)


def profile_overlay(
    path: Path,
    chainage_m: np.ndarray,
    reference_mm: np.ndarray,
    estimate_mm: np.ndarray,
    title: str,
    window_m: float = 600.0,
) -> Path:
    """Measured vs estimated over the whole run and a zoomed window (each line
    min/max-decimated to the axes' pixel columns)."""
    fig = _figure(11, 7)
    _margins(fig, 0.8, 0.15, 0.55, 0.4, hspace=0.4)
    axes = fig.subplots(2, 1)
    has_ref = bool(np.isfinite(reference_mm).any())
    for ax, sel in ((axes[0], slice(None)), (axes[1], None)):
        if sel is None:
            ok = np.flatnonzero(np.isfinite(reference_mm) & np.isfinite(estimate_mm))
            mid = chainage_m[ok[ok.size // 2]] if ok.size else chainage_m[chainage_m.size // 2]
            sel = (chainage_m >= mid - window_m / 2) & (chainage_m <= mid + window_m / 2)
        cols = _columns(ax) * COLUMNS_PER_PIXEL
        if has_ref:
            ax.plot(
                *minmax_decimate(chainage_m[sel], reference_mm[sel], cols),
                lw=0.8,
                label="measured (optical TG)",
                color="#2868dc",
            )
        ax.plot(
            *minmax_decimate(chainage_m[sel], estimate_mm[sel], cols),
            lw=0.8,
            label="estimated (IWS)",
            color="#e65a1e",
            alpha=0.85,
        )
        ax.set_xlabel("chainage [m]")
        ax.set_ylabel("longitudinal level [mm]")
        ax.grid(alpha=0.3)
    axes[0].set_title(title)
    axes[1].set_title(f"zoom: {window_m:.0f} m around the middle of the run", fontsize=9)
    axes[0].legend(loc="upper right")
    return _save(fig, path)


def _pixel_density(ax: Axes, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The points of a scatter on ``ax`` (limits set) by the PNG pixel they fall on:
    (x, y) of a point inside each occupied pixel, in data units, and the number of points in it."""
    px = np.floor(ax.transData.transform(np.column_stack([x, y]))).astype(np.int64)
    cells, counts = np.unique(px, axis=0, return_counts=True)
    # a quarter pixel in: Agg draws a ',' marker at exactly x.5 on either side (rows left empty)
    centre = ax.transData.inverted().transform(cells + 0.25)
    return centre[:, 0], centre[:, 1], counts


def scatter(path: Path, reference_mm: np.ndarray, estimate_mm: np.ndarray, r: float, title: str = "") -> Path:
    """Estimated against measured, one dot per pixel the points fall on, its
    darkness that of the points stacked there at alpha 0.4 (as if each were drawn)."""
    ok = np.isfinite(reference_mm) & np.isfinite(estimate_mm)
    fig = _figure(5, 5)
    _margins(fig, 0.9, 0.3, 0.55, 0.35)  # room for labels such as "−10.0"
    ax = fig.subplots()
    lim = float(np.nanmax(np.abs(reference_mm[ok])) * 1.1) if ok.any() else 1.0
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    if ok.any():
        px, py, n = _pixel_density(ax, reference_mm[ok], estimate_mm[ok])
        depth = np.minimum(n, 8)  # a handful of draw calls, one per stacking depth (8 x 0.4: black)
        for level in np.unique(depth):
            sel = depth == level
            ax.plot(px[sel], py[sel], ",", alpha=float(1 - 0.6**level), color="#444")
    ax.plot([-lim, lim], [-lim, lim], color="#e65a1e", lw=1)
    ax.set_xlabel("measured [mm]")
    ax.set_ylabel("estimated [mm]")
    ax.set_title(f"{title}  R = {r:.3f}".strip())
    ax.grid(alpha=0.3)
    return _save(fig, path)


# --------------------------------------------------------------------------- report figures


@dataclass(frozen=True)
class SectionSD:
    """A run's section SD along the line, shape (k,) each (NaN: under the coverage limit)."""

    start_m: np.ndarray
    end_m: np.ndarray
    estimate_sd_mm: np.ndarray
    reference_sd_mm: np.ndarray | None


_RUN_COLOURS = ("#e65a1e", "#2a9d4b", "#8e44ad", "#c0392b", "#d4a017", "#16a2b8", "#7f5539", "#555555")


def run_colour(i: int) -> str:
    return _RUN_COLOURS[i % len(_RUN_COLOURS)]


def wavelength_axes(ax: Axes, lo: float, hi: float) -> None:
    """Log-log PSD axes by wavelength from ``hi`` (left) to ``lo`` [m], plain tick labels."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, LogLocator, NullFormatter, NullLocator

    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.xaxis.set_major_locator(
        FixedLocator([t for t in (1.5, 2, 3, 5, 7, 10, 15, 25, 40, 50) if lo <= t <= hi])
    )
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _p: f"{v:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.yaxis.set_major_locator(LogLocator(base=10, numticks=12))
    ax.yaxis.set_major_formatter(FuncFormatter(_plain_log_label))
    ax.yaxis.set_minor_locator(NullLocator())  # 8 unlabelled ticks a decade: costly to lay out, say nothing
    ax.set_xlim(hi, lo)  # long wavelengths left, as frequency increases to the right
    ax.set_xlabel("wavelength [m]")
    ax.set_ylabel("PSD [mm² m]")


def spectra_welch(
    path: Path,
    items: list[tuple[str, Any]],
    band_m: tuple[float, float],
    band_name: str = "D1",
    title: str = "",
) -> Path:
    """Welch PSDs of measured vs estimated by wavelength, one panel per run
    (the paper's Figure 7); ``items``: (run id, :class:`estimator.analysis.WelchSpectra`).
    One run's figure is one panel of a campaign's (:func:`mosaic`)."""
    n = len(items)
    cols = min(n, 3)
    rows = (n + cols - 1) // cols
    fig = _figure(4.6 * cols + 0.6, 3.6 * rows)
    top_in = 0.75 if n > 1 or title else 0.35  # one panel (a run's, a campaign tile): no suptitle
    _margins(fig, 0.75, 0.3, 0.55, top_in, wspace=0.32 * 3 / cols, hspace=0.48)
    axes = fig.subplots(rows, cols, squeeze=False)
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
        wavelength_axes(ax, lo, hi)
        ax.set_title(f"{run_id}: Welch, {s.segments} × {s.segment_m:g} m segments", fontsize=9)
        ax.grid(alpha=0.3, which="major")
        ax.grid(alpha=0.12, which="minor", axis="x")
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=8, loc="lower left")
    if n > 1 or title:
        fig.suptitle(
            title or "Spectra of measured vs estimated level (Welch-averaged)", y=1 - 0.2 / (3.6 * rows)
        )
    return _save(fig, path)


def r_vs_speed(path: Path, items: list[tuple[str, Any, float | None]], title: str = "") -> Path:
    """R against speed, binned by speed within each run (the paper's Figure 9);
    ``items``: (run id, :class:`estimator.analysis.SpeedBins`, the run's overall R)."""
    fig = _figure(10, 4.5)
    _margins(fig, 0.75, 2.15, 0.55, 0.35)  # the legend right of the axes: it hid the fastest runs
    ax = fig.subplots()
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
    if ax.get_legend_handles_labels()[0]:  # a run of one speed too short for a bin has none
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    ax.set_title(title or "R against speed (dotted: the run's overall R)")
    return _save(fig, path)


def section_sd(path: Path, items: list[tuple[str, SectionSD]], title: str = "") -> Path:
    """Section SD along the line: each run's estimate (solid) beside the optical
    reference's (dashed); ``items``: (run id, its :class:`SectionSD`)."""
    ncol = min(2 * len(items), 4)  # "run007: optical reference" x 4 fits the 11 in width
    legend_rows = -(-sum(1 + (s.reference_sd_mm is not None) for _, s in items) // ncol)
    legend_in = 0.2 + 0.19 * legend_rows
    fig = _figure(11, 4.2 + legend_in)
    _margins(fig, 0.75, 0.15, 0.6 + legend_in, 0.35)
    ax = fig.subplots()
    for i, (run_id, s) in enumerate(items):
        c = run_colour(i)
        xs = np.column_stack([s.start_m, s.end_m]).ravel()
        ax.plot(xs, np.repeat(s.estimate_sd_mm, 2), color=c, lw=1.6, label=f"{run_id}: estimated")
        if s.reference_sd_mm is not None:
            ref = np.repeat(s.reference_sd_mm, 2)
            ax.plot(xs, ref, color=c, lw=1.2, ls="--", label=f"{run_id}: optical reference")
    ax.set_xlabel("chainage [m] (sections of 200 m, aligned to multiples of 200 m)")
    ax.set_ylabel("SD of longitudinal level [mm]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    fig.legend(
        *ax.get_legend_handles_labels(), fontsize=8, ncol=ncol, loc="lower center", bbox_to_anchor=(0.5, 0.01)
    )
    ax.set_title(title or "Track quality per 200 m section")
    return _save(fig, path)
