"""The equalizer's settings against the worst case (docs/accuracy-log.md "Equalizer").

    .venv/bin/python -m samples.equalizer_sweep OUT_DIR [--variants 6:0.5-25:0.3,...]

``OUT_DIR`` is a campaign made by ``python -m samples.accuracy OUT_DIR --worlds W
--models coach10`` (its runs and its ``VEHICLE-W-coach10.toml``, the calibration
on cal160: the parametric fit is not redone).  For every variant
``BANDS:LO-HI:PRIOR_SD`` it fits the equalizer on cal160 after that fit
(:func:`estimator.calibration.fit_equalizer_runs`), writes
``VEHICLE-W-coach10-eq-<variant>.toml``, estimates every run with it (batch) and
prints R per run beside the calibration without it (``none``), measured in the
same sitting; ``OUT_DIR/equalizer_sweep.json`` holds every row.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from estimator.correction import EqualizerSettings
from schemas import atomic

DEFAULT_VARIANTS = "6:0.5-25:0.3"
#: the first line of a VEHICLE.toml's equalizer block (trackforce.vehicle.equalizer_toml)
EQUALIZER_HEAD = "# output correction G(f)"


def parse_variant(text: str) -> EqualizerSettings:
    """``BANDS:LO-HI:PRIOR_SD[:SMOOTH_SD|SMOOTH_SD...][:speeds]`` (e.g. ``6:0.5-25:0.3``,
    ``16:0.5-25:1:0.03|0.1|inf``: the roughness prior's sd, several chosen by held-out
    folds; ``6:0.5-25:1:-:speeds``: no roughness prior, fitted on the target speeds' bands;
    ``16:0.5-25:1:-:band:curv18``: the curvature prior in linear Hz on the scale v / 18 m;
    ``6:0.5-25:1:-:splitgeo`` / ``split18``: each band split to at most v / L Hz, L the
    model's bogie spacing / 18 m),
    or ``e:EDGE/EDGE/...:PRIOR_SD[...]`` (explicit band edges in Hz), as settings."""
    try:
        bands, span, sd, *rest = text.split(":")
        objective, curv = "band", None
        split: float | str | None = None
        while rest and rest[-1] != "-" and not rest[-1][:1].isdigit() and rest[-1] != "inf":
            tok = rest.pop()
            if tok.startswith("curv"):
                curv = float(tok[4:])
            elif tok == "splitgeo":
                split = "geometry"
            elif tok.startswith("split"):
                split = float(tok[5:])
            elif tok in ("band", "speeds"):
                objective = tok
            else:
                raise ValueError(tok)
        if len(rest) > 1:
            raise ValueError(text)
        smooth = tuple(float(x) for x in rest[0].split("|")) if rest and rest[0] != "-" else ()
        if bands == "e":
            return EqualizerSettings.of_edges(
                tuple(float(x) for x in span.split("/")), float(sd), smooth, objective, curv, split
            )
        lo, hi = span.split("-")
        return EqualizerSettings(
            int(bands), float(lo), float(hi), float(sd), None, smooth, objective, curv, split
        )
    except ValueError:
        raise SystemExit(
            f"variant {text!r}: expected BANDS:LO-HI:PRIOR_SD, e.g. {DEFAULT_VARIANTS}"
        ) from None


def sweep(out: Path, variants: list[EqualizerSettings], echo=print) -> dict[str, Any]:
    from estimator.calibration import fit_equalizer_runs
    from trackforce.stages.calibrate import calibration_runs
    from trackforce.stages.estimate import estimate_run
    from trackforce.stages.report import report_run
    from trackforce.vehicle import equalizer_toml, load_vehicle

    runs_dir = out / "campaign" / "runs"
    run_dirs = sorted(p for p in runs_dir.iterdir() if (p / "recording.parquet").exists())
    world = run_dirs[0].name.split("-", 1)[0]
    base = out / f"VEHICLE-{world}-coach10.toml"
    cal_dir = runs_dir / f"{world}-cal160"
    _, params = load_vehicle(base)
    lag_m = float(_calibration_table(base).get("lag_m", 0.0))
    _, cal_runs = calibration_runs(cal_dir, params_path=base)
    rows: list[dict[str, Any]] = []
    fits: dict[str, Any] = {}

    def measure(label: str, path: Path) -> None:
        for d in run_dirs:
            estimate_run(d, path)
            m = report_run(d, figures=False)
            rows.append({"world": world, "variant": label, "run": d.name.split("-", 1)[1], "r": m["r"]})

    text = base.read_text()
    # the campaign's file as it is: "none" without an equalizer, "base" with its own
    plain = text.split(EQUALIZER_HEAD)[0].rstrip() + "\n"
    ref_label = "base" if plain != text else "none"
    measure(ref_label, base)
    for st in variants:
        t = time.perf_counter()
        fit = fit_equalizer_runs(cal_runs, params, lag_m, st)
        path = (
            out
            / f"VEHICLE-{world}-coach10-eq-{st.label().replace('/', '_').replace(' ', '_').replace(',', '_')}.toml"
        )
        atomic.write_text(path, plain + "\n" + "\n".join(equalizer_toml(fit)) + "\n")
        fits[st.label()] = fit.to_dict()
        echo(
            f"{world} {st.label()}: fitted in {time.perf_counter() - t:.1f} s, smooth_sd {fit.smooth_sd} "
            f"(held-out rms {' '.join(f'{a:g}:{b:.5f}' for a, b in fit.smooth_cv)}), held out ({fit.holdout}) "
            f"{fit.r_holdout_before:.4f} -> {fit.r_holdout_after:.4f}; gain "
            + " ".join(
                f"{g:.2f}/{p:+.0f}" for g, p in zip(fit.equalizer.gain, fit.equalizer.phase_deg, strict=True)
            )
        )
        measure(st.label(), path)
    estimate_run(cal_dir, base)  # leave the campaign's profiles as the calibration made them
    old = out / "equalizer_sweep.json"
    if old.exists():  # earlier variants kept (the same label: this sitting's)
        prev = json.loads(old.read_text())
        labels = {r["variant"] for r in rows}
        rows = [r for r in prev["rows"] if r["variant"] not in labels] + rows
        fits = {k: v for k, v in prev["fits"].items() if k not in fits} | fits
    result = {"world": world, "set": out.name, "rows": rows, "fits": fits}
    atomic.write_text(out / "equalizer_sweep.json", json.dumps(result, indent=1))
    return result


def _calibration_table(path: Path) -> dict[str, Any]:
    import tomllib

    return tomllib.loads(path.read_text()).get("calibration", {})


def compact(results: list[dict[str, Any]]) -> str:
    """Per variant: the worst R over every set and run (and where), the largest loss
    against ``none`` (and where), each set's worst R and its mean change against ``none``."""
    sets = [r.get("set", r["world"]) for r in results]
    get = {
        (s, row["variant"], row["run"]): row["r"]
        for s, r in zip(sets, results, strict=True)
        for row in r["rows"]
    }
    variants = list(dict.fromkeys(row["variant"] for r in results for row in r["rows"]))
    ref = "base" if "base" in variants else "none"
    head = f"| variant | worst R (where) | largest loss vs {ref} (where) | " + " | ".join(
        f"{s}: worst / mean delta" for s in sets
    )
    lines = [head + " |", "|" + "---|" * (3 + len(sets))]
    for v in variants:
        have = {(s, run): x for (s, vv, run), x in get.items() if vv == v}
        w = min(have, key=lambda k: have[k])
        d = {k: x - get[(k[0], ref, k[1])] for k, x in have.items()}
        dk = min(d, key=lambda k: d[k])
        cells = []
        for s in sets:
            mine = [x for (ss, _), x in have.items() if ss == s]
            md = [x for (ss, _), x in d.items() if ss == s]
            cells.append(f"{min(mine):.4f} / {sum(md) / len(md):+.4f}")
        lines.append(
            f"| {v} | {have[w]:.4f} ({w[0]} {w[1]}) | {d[dk]:+.4f} ({dk[0]} {dk[1]}) | "
            + " | ".join(cells)
            + " |"
        )
    return "\n".join(lines)


def table(results: list[dict[str, Any]]) -> str:
    """Per variant: R per world/run (columns), the worst case and where it is, and the
    change of the worst case against ``none``."""
    runs = ["cal160", "v200", "v100", "acc160", "stop160", "dec160"]
    sets = [(i, r.get("set", r["world"])) for i, r in enumerate(results)]
    variants = list(dict.fromkeys(row["variant"] for r in results for row in r["rows"]))
    ref = "base" if "base" in variants else "none"
    get = {(i, row["variant"], row["run"]): row["r"] for i, r in enumerate(results) for row in r["rows"]}
    head = f"| variant | worst R (run) | min delta vs {ref} (run) | " + " | ".join(
        f"{w} {run}" for i, w in sets for run in runs
    )
    lines = [head + " |", "|" + "---|" * (3 + len(sets) * len(runs))]
    for v in variants:
        vals = {(i, w, run): get.get((i, v, run)) for i, w in sets for run in runs}
        have = {k: x for k, x in vals.items() if x is not None}
        worst_k = min(have, key=lambda k: have[k])
        deltas = {k: x - get[(k[0], ref, k[2])] for k, x in have.items()}
        dk = min(deltas, key=lambda k: deltas[k])
        cells = " | ".join("-" if x is None else f"{x:.4f}" for x in vals.values())
        lines.append(
            f"| {v} | {have[worst_k]:.4f} ({worst_k[1]} {worst_k[2]}) | "
            f"{deltas[dk]:+.4f} ({dk[1]} {dk[2]}) | {cells} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description="the equalizer's settings against the worst case")
    ap.add_argument("out", type=Path, nargs="+", help="campaign folder(s) of samples.accuracy")
    ap.add_argument("--variants", default=DEFAULT_VARIANTS, help="BANDS:LO-HI:PRIOR_SD, comma-separated")
    ap.add_argument("--tables", action="store_true", help="only print the table of existing sweeps")
    ap.add_argument(
        "--compact", action="store_true", help="one line per variant: worst cases and mean changes"
    )
    a = ap.parse_args()
    if a.tables:
        results = [json.loads((o / "equalizer_sweep.json").read_text()) for o in a.out]
    else:
        results = [sweep(o, [parse_variant(v) for v in a.variants.split(",")]) for o in a.out]
    print(compact(results) if a.compact else table(results))


if __name__ == "__main__":
    main()
