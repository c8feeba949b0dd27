"""The report figures at a bounded cost: a long line is decimated to its
per-pixel-column minimum and maximum (every peak stays, the drawn pixels are
the same), a dense scatter is drawn once per occupied pixel, and a campaign's
spectra figure is a mosaic of the runs' own figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from viz import figures


def _ink(path) -> np.ndarray:  # noqa: ANN001
    """Pixels that are not white (what a line covers)."""
    a = np.asarray(Image.open(path).convert("L"), dtype=np.int16)
    return a < 250


def test_minmax_decimation_keeps_every_columns_extremes_in_order() -> None:
    rng = np.random.default_rng(3)
    x = np.arange(200_000) * 0.25
    y = rng.normal(size=x.size)
    y[[1234, 99_999]] = [25.0, -30.0]  # two isolated peaks
    y[50_000:50_040] = np.nan  # a masked stretch
    xs, ys = figures.minmax_decimate(x, y, 1000)
    assert xs.size <= 3 * 1000 and np.all(np.diff(xs) >= 0)
    assert np.nanmax(ys) == 25.0 and np.nanmin(ys) == -30.0
    assert np.isnan(ys).any()  # the gap still breaks the line
    edges = np.linspace(x[0], x[-1], 1001)
    col = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, 999)
    for c in (0, 17, 500, 999):  # each column's extremes are kept exactly
        sel = col == c
        dsel = np.clip(np.searchsorted(edges, xs, side="right") - 1, 0, 999) == c
        assert np.nanmax(ys[dsel]) == np.nanmax(y[sel]) and np.nanmin(ys[dsel]) == np.nanmin(y[sel])
    short_x, short_y = figures.minmax_decimate(x[:1500], y[:1500], 1000)
    assert short_x is not None and short_x.size == 1500  # short series unchanged


def test_decimated_profile_draws_the_pixels_of_the_whole_series(
    tmp_path, monkeypatch: pytest.MonkeyPatch
) -> None:  # noqa: ANN001
    rng = np.random.default_rng(4)
    x = 12_000 + np.arange(120_000) * 0.25  # a 30 km run at 0.25 m
    ref = np.convolve(rng.normal(size=x.size), np.ones(20) / 20, "same")
    est = ref + 0.3 * rng.normal(size=x.size)
    est[60_000] = 9.0  # a peak a plain subsampling would lose
    a = figures.profile_overlay(tmp_path / "a.png", x, ref, est, "decimated")
    monkeypatch.setattr(figures, "minmax_decimate", lambda x, y, _c: (x, y))
    b = figures.profile_overlay(tmp_path / "b.png", x, ref, est, "decimated")
    ia, ib = _ink(a), _ink(b)
    assert ia.shape == ib.shape
    assert (ia != ib).mean() < 0.01, (ia != ib).mean()  # antialiasing differences only
    top = ia[: ia.shape[0] // 2]  # the whole-run panel reaches the peak's height as the full line does
    rows_a, rows_b = np.flatnonzero(top.any(axis=1)), np.flatnonzero(ib[: ib.shape[0] // 2].any(axis=1))
    assert rows_a.min() == rows_b.min()


def test_scatter_draws_each_occupied_pixel_once_on_the_pngs_pixel_grid(tmp_path) -> None:  # noqa: ANN001
    rng = np.random.default_rng(5)
    x = rng.normal(size=100_000)
    fig = figures._figure(5, 5)
    ax = fig.subplots()
    ax.set_xlim(-4, 4)
    ax.set_ylim(-4, 4)
    px, py, n = figures._pixel_density(ax, x, x + 0.3 * rng.normal(size=x.size))
    assert n.sum() == 100_000 and px.size == n.size < 100_000
    centres = ax.transData.transform(np.column_stack([px, py]))
    assert np.allclose(centres % 1, 0.25)  # inside its pixel: no pixel column left empty between cells
    assert len({tuple(c) for c in np.floor(centres).astype(int).tolist()}) == px.size
    # a scatter with a point in every pixel is drawn with no white row or column: a lattice
    # 0.63 px apart (600 x 600 points over +-1 of the +-1.1 limits, 418 x 451 px of axes), so
    # each pixel holds one or two points (random points, 2 000 000 of them, cost 4x the time)
    g = np.linspace(-1.0, 1.0, 600)
    gx, gy = np.meshgrid(g, g)
    out = figures.scatter(tmp_path / "s.png", gx.ravel(), gy.ravel(), 0.0)
    ink = _ink(out)
    h, w = ink.shape
    assert ink[int(h * 0.3) : int(h * 0.7), int(w * 0.4) : int(w * 0.6)].all()


def test_campaign_spectra_mosaic_tiles_the_runs_figures(tmp_path) -> None:  # noqa: ANN001
    tiles = []
    for i, colour in enumerate(("red", "blue", "green", "black")):
        p = tmp_path / f"t{i}.png"
        Image.new("RGB", (40, 30), colour).save(p)
        tiles.append(p)
    out = figures.mosaic(tmp_path / "m.png", [*tiles[:3], tiles[3].read_bytes()], cols=3)
    im = Image.open(out).convert("RGB")
    assert im.size == (120, 60)
    assert im.getpixel((5, 5)) == (255, 0, 0) and im.getpixel((85, 5)) == (0, 128, 0)
    assert im.getpixel((5, 35)) == (0, 0, 0) and im.getpixel((85, 35)) == (255, 255, 255)


def test_pooling_many_runs_gives_each_key_the_percentiles_of_its_runs() -> None:
    from viz.campaign_figures import _percentiles, _pooled

    keys = [np.array([100.0, 105.0]), np.array([105.0, 110.0]), np.array([100.0, 105.0, 110.0])]
    vals = [np.array([0.9, 0.8]), np.array([0.7, np.nan]), np.array([0.5, 0.6, 0.4])]
    at, groups = _pooled(keys, vals)
    assert at.tolist() == [100.0, 105.0, 110.0]
    assert [sorted(g.tolist()) for g in groups] == [[0.5, 0.9], [0.6, 0.7, 0.8], [0.4]]  # NaN left out
    p = _percentiles(groups)
    assert p.shape == (5, 3) and p[2].tolist() == pytest.approx([0.7, 0.7, 0.4])  # the medians
    assert (p[0] <= p[1]).all() and (p[1] <= p[2]).all() and (p[3] <= p[4]).all()


def test_a_campaign_of_many_runs_gets_pooled_figures_and_a_few_runs_one_line_each(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Beyond MANY_RUNS the campaign's R-vs-speed, section and spectra figures are the
    runs' distribution (their captions say so), drawn with a number of artists that does
    not grow with the runs; up to it, one line per run as before."""
    from estimator.analysis import SpeedBins, WelchSpectra
    from trackforce.stages import report_html
    from trackforce.stages.report_summary import RunSummary
    from viz import campaign_figures
    from viz.figures import SectionSD

    rng = np.random.default_rng(1)
    wl = np.geomspace(1.5, 50.0, 60)

    def run(i: int) -> RunSummary:
        start = np.arange(0.0, 1000.0, 200.0) + 200.0 * (i % 3)
        speeds = np.arange(100.0, 200.0, 5.0)[i % 4 : i % 4 + 5]
        psd = 1e-2 * wl**2 * rng.lognormal(0, 0.2, wl.size)
        return RunSummary(
            run_dir=tmp_path / f"r{i}",
            run_id=f"r{i}",
            run_info={},
            metrics={"r": 0.9, "rmse_mm": 0.5},
            band="D1",
            band_m=(3.0, 25.0),
            has_reference=True,
            speed_kmh=150.0,
            speed_spread_kmh=2.0,
            duration_s=10.0,
            n_defects=0,
            worst_defects=[],
            sections=SectionSD(start, start + 200.0, rng.uniform(0.5, 1.5, 5), rng.uniform(0.5, 1.5, 5)),
            spectra=WelchSpectra(wl, psd, psd * 0.8, 200.0, 4),
            speed_bins=SpeedBins(speeds, rng.uniform(0.7, 0.99, speeds.size), np.full(speeds.size, 900), 5.0),
            provenance=[],
            estimate_step={},
        )

    drawn: list[int] = []
    save = campaign_figures._save

    def counting(fig, path: Path) -> Path:  # noqa: ANN001
        drawn.append(sum(len(ax.lines) + len(ax.collections) for ax in fig.axes))
        return save(fig, path)

    monkeypatch.setattr(campaign_figures, "_save", counting)  # count what each pooled figure draws
    for n in (9, 300):
        folder = tmp_path / f"c{n}"
        figs = report_html._figures(folder, [run(i) for i in range(n)])
        assert [f.png.name for f in figs] == ["spectra_welch.png", "r_vs_speed.png", "sections.png"]
        assert all("pooled" in f.caption for f in figs), [f.caption for f in figs]
        assert all(f.png.stat().st_size > 5000 for f in figs)
    assert drawn[:3] == drawn[3:]  # the same artists for 9 runs as for 300
    few = report_html._figures(tmp_path / "c8", [run(i) for i in range(campaign_figures.MANY_RUNS)])
    assert not any("pooled" in f.caption for f in few)
