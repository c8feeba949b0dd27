"""VEHICLE.toml, the vehicle-parameter file: read by ``estimate --params`` and
``calibrate --params``, written by ``calibrate``.

    model = "coach10"
    [params]
    m_w = 1813.0   # kg, 68 % interval [...], 95 % [...] (calibrated on simulated vehicles), local sd ...
    ...
    [calibration]  # written by calibrate: the runs and the fit's figures
    [equalizer]    # optional (calibrate --equalizer): the output correction G(f), read by estimate
"""

from __future__ import annotations

import json
import os
import tomllib
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from estimator.calibration import CalibrationResult
from estimator.correction import EQUALIZER_VERSION, Equalizer, EqualizerFit
from estimator.models import DEFAULT_MODEL, MODELS, VehicleParams, default_params, get_model
from ingest.ingest_key import stored_meta
from schemas import atomic
from schemas.errors import ConfigError, ParameterError


def _read_toml(path: Path) -> dict[str, Any]:
    """A VEHICLE.toml's document (exit 2 naming the file if it is missing or not TOML)."""
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError("parameter file not found", file=path) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"not valid TOML: {exc}", file=path) from None


def load_vehicle(path: Path | None, model: str | None = None) -> tuple[str, VehicleParams]:
    """(model name, parameters) from a VEHICLE.toml: ``model = "..."`` and a
    ``[params]`` table (or top-level keys).  ``model`` given here must agree
    with the file's; without a file, the model's defaults (Table 2 derived)."""
    if path is None:
        name = model or DEFAULT_MODEL
        return name, default_params(name)
    doc = _read_toml(path)
    file_model = doc.get("model")
    if file_model is not None and model is not None and file_model != model:
        raise ConfigError(
            f"parameters are for model {file_model!r}, but --model {model!r} was asked", file=path
        )
    values = doc.get("params", {k: v for k, v in doc.items() if not isinstance(v, dict) and k != "model"})
    if not values and file_model is None:  # nothing of a vehicle: defaults would be used silently
        what = " (its [source] / [channels]: a channel map?)" if {"source", "channels"} & set(doc) else ""
        raise ConfigError(
            f'holds no vehicle parameters{what}: a VEHICLE.toml has model = "..." and a [params] '
            "table, as `trackforce calibrate --out` writes it",
            file=path,
        )
    name = model or file_model or _model_of(values, path)
    try:
        return name, get_model(name).params_type.from_mapping(values, where=str(path))
    except ParameterError as exc:
        raise ParameterError(exc.problem, file=path) from None


def _sources_sha256(run_dir: Path) -> list[str]:
    """The sha256 of the raw file(s) ``run_dir`` was ingested from (its ``run.json``
    ingest key), in order: what the run is wherever its folder is; [] if unknown."""
    key = stored_meta(run_dir).get("ingest_key")
    sources = key.get("sources") if isinstance(key, dict) else None
    if not isinstance(sources, list):
        return []
    shas = [s.get("sha256") for s in sources if isinstance(s, dict)]
    return [str(s) for s in shas if s] if len(shas) == len(sources) else []


def _calibration_table(path: Path) -> dict[str, Any]:
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        return {}
    table = doc.get("calibration")
    return table if isinstance(table, dict) else {}


def _strings(value: object) -> list[str]:
    return [str(v) for v in value] if isinstance(value, list) else []


def calibration_run_dirs(path: Path) -> list[Path | None]:
    """The run folders the VEHICLE.toml at ``path`` was fitted on, found from any
    working folder: ``[calibration] runs_relative`` (relative to the file's own
    folder, so a campaign moved or copied with its VEHICLE.toml still finds its
    runs), else ``runs`` (absolute as ``calibrate`` writes them; a relative entry,
    as older versions wrote it, is tried from the file's folder and then from the
    current one).  None where a run is not found; [] for a file without the table."""
    table = _calibration_table(path)
    runs, relative = _strings(table.get("runs")), _strings(table.get("runs_relative"))
    base = path.resolve().parent
    found: list[Path | None] = []
    for i, r in enumerate(runs):
        tries = [base / relative[i]] if i < len(relative) else []
        tries += [Path(r)] if Path(r).is_absolute() else [base / r, Path(r)]
        tries = [Path(os.path.normpath(t)) for t in tries]
        found.append(next((t for t in tries if t.is_dir()), None))
    return found


def calibrated_on(path: Path, run_dir: Path) -> bool:
    """True if the VEHICLE.toml at ``path`` was fitted on ``run_dir``: one of its
    :func:`calibration_run_dirs` is that folder, or the run holds the same raw
    recording (``[calibration] run_sources_sha256``, so a run folder moved away from
    its VEHICLE.toml is still known): that run's figures with these parameters are
    in-sample, not a validation.  False for a file without a ``[calibration]``
    table, or one that cannot be read."""
    for d in calibration_run_dirs(path):
        try:
            if d is not None and os.path.samefile(d, run_dir):
                return True
        except OSError:
            continue
    stored = _calibration_table(path).get("run_sources_sha256")
    own = _sources_sha256(run_dir)
    return bool(own) and isinstance(stored, list) and any(_strings(s) == own for s in stored)


def _model_of(values: dict[str, Any], path: Path) -> str:
    """The one model whose parameter names hold every key of a file that names no model."""
    fits = [m for m in MODELS if set(values) <= set(get_model(m).params_type.names())]
    if len(fits) == 1 or (fits and not values):
        return fits[0]
    if not fits:
        raise ConfigError(
            f"unknown parameter(s) {sorted(values)}: no model has them all; name the model with "
            f'model = "..." (one of {", ".join(MODELS)})',
            file=path,
        )
    raise ConfigError(f'parameters fit models {fits}: add model = "..." to say which', file=path)


def vehicle_toml(result: CalibrationResult, run_dir: Path | Sequence[Path], out: Path | None = None) -> str:
    """The VEHICLE.toml text: model, [params], and the fit as comments and a [calibration]
    table.  Its runs are written absolute, relative to ``out``'s folder (where the file
    goes; None: not written) and by the sha256 of their raw files, for
    :func:`calibration_run_dirs` and :func:`calibrated_on` from any working folder."""
    dirs = [run_dir] if isinstance(run_dir, Path) else list(run_dir)
    absolute = [d.resolve() for d in dirs]
    relative = [Path(os.path.relpath(d, out.resolve().parent)).as_posix() for d in absolute] if out else []
    lines = [
        f"# vehicle parameters fitted by `trackforce calibrate` on {', '.join(map(str, dirs))}",
        f"# R {result.r_start:.4f} -> {result.r_fit:.4f}, RMSE {result.rmse_start_mm:.3f} -> {result.rmse_fit_mm:.3f} mm",
        f'model = "{result.model}"',
        "",
        "[params]",
    ]
    fitted = {f.name: f for f in result.fitted}
    for k, v in result.params.to_dict().items():
        f = fitted.get(k)
        note = f"  # {result.params.unit(k)}"
        if f is not None:
            (a, b), (c, d) = f.interval(68), f.interval(95)
            note += (
                f", 68 % interval [{a:.4g}, {b:.4g}], 95 % [{c:.4g}, {d:.4g}] ("
                + ("profile likelihood" if f.profile is not None else "calibrated on simulated vehicles")
                + f"), local sd {f.sd:.3g}"
            )
            if not f.identified and np.isfinite(f.prior_ratio):
                note += ", NOT IDENTIFIED by the calibration run(s): its prior decides it"
            if f.at_bound:
                note += ", AT BOUND: poorly identified"
            elif f.sd > f.value and not np.isfinite(f.prior_ratio):
                note += ", poorly identified (sd > value)"
        else:
            note += ", not fitted"
        lines.append(f"{k} = {v!r}{note}")
    lines += [
        "",
        "[calibration]",
        "runs = " + _toml_strings(map(str, absolute)),
        *(["runs_relative = " + _toml_strings(relative) + "  # from this file's folder"] if out else []),
        "run_sources_sha256 = ["
        + ", ".join(_toml_strings(_sources_sha256(d)) for d in absolute)
        + "]  # each run's raw file(s): the run wherever its folder goes",
        f"r_start = {result.r_start!r}",
        f"r_fit = {result.r_fit!r}",
        f"rmse_start_mm = {result.rmse_start_mm!r}",
        f"rmse_fit_mm = {result.rmse_fit_mm!r}",
        f"lag_m = {result.lag_m!r}",
        f"speeds_kmh = {list(calibrated_speeds_kmh(result))!r}  # D1 fitted at these speeds: "
        "estimate warns where a run leaves them",
        f"at_bound = {result.at_bound!r}".replace("'", '"'),
        f'intervals = "{result.intervals}"  # factors: the local sd scaled; profile: the profile likelihood',
        f"interval_factors = {[result.interval_factors[p] for p in (68, 95)]!r}  # x the local sd of log(value)"
        + (" (not used: profile)" if result.intervals == "profile" else ""),
        f"competing_modes = {len(result.modes)}  # other optima as good within the 95 % level; the intervals hold them",
        "warnings = "
        + _toml_strings(result.warnings())
        + "  # calibrate's; estimate carries them to the report",
    ]
    lines += [f"# {m.describe()}" for m in result.modes]
    for p in (68, 95):  # the calibrated intervals as data (docs/accuracy-log.md "Uncertainties")
        lines += ["", f"[calibration.interval_{p}]"]
        lines += [f"{f.name} = [{f.interval(p)[0]!r}, {f.interval(p)[1]!r}]" for f in result.fitted]
    if result.equalizer is not None:
        lines += ["", *equalizer_toml(result.equalizer)]
    lines.append("")
    return "\n".join(lines)


def calibrated_speeds_kmh(result: CalibrationResult) -> tuple[float, float]:
    """The speeds [km/h] a calibration speaks for: the range it fitted D1 at
    (``transfer_kmh``, widened to the runs' own speeds), or the runs' own speeds
    where it fitted their band only."""
    own = [v for v in result.run_speeds_kmh if np.isfinite(v)]
    ends = list(result.transfer_kmh or ()) + own
    if not ends:
        return float("nan"), float("nan")
    return float(min(ends)), float(max(ends))


def load_calibration_warnings(path: Path | None) -> list[str]:
    """``[calibration] warnings`` of a VEHICLE.toml: what ``calibrate`` warned about
    these parameters ([]: no file, none, or a file written before they were kept)."""
    if path is None:
        return []
    return _strings(_calibration_table(path).get("warnings"))


def load_calibrated_speeds(path: Path | None) -> tuple[float, float] | None:
    """``[calibration] speeds_kmh`` of a VEHICLE.toml (None: no file, or a file without it,
    e.g. written by hand or by an older calibrate)."""
    if path is None:
        return None
    table = _read_toml(path).get("calibration")
    value = table.get("speeds_kmh") if isinstance(table, dict) else None
    if value is None:
        return None
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(
            f"[calibration] speeds_kmh {value!r} must be two numbers [lo, hi]", file=path
        ) from None
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo <= hi):
        raise ConfigError(f"[calibration] speeds_kmh {value!r} must be 0 <= lo <= hi", file=path)
    return lo, hi


def _toml_strings(values: Iterable[str]) -> str:
    """A TOML array of basic strings (json's escaping is TOML's for these)."""
    return "[" + ", ".join(json.dumps(v) for v in values) + "]"


def _floats(values: Sequence[float]) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def equalizer_toml(fit: EqualizerFit) -> list[str]:
    """The ``[equalizer]`` table (read by :func:`load_equalizer`) and its fit as ``[equalizer.fit]``."""
    eq, st = fit.equalizer, fit.settings
    sd = np.asarray(fit.sd).reshape(-1, 2)
    lines = [
        "# output correction G(f) in time frequency, applied to the model's output before it is",
        "# gridded (`estimate --no-equalizer` turns it off; streaming: its causal part): G = gain * exp(i phase) at each",
        "# band's centre, smooth between centres (raised-cosine in log f), 1 outside edges_hz",
        "[equalizer]",
        f"version = {EQUALIZER_VERSION}",
        f"edges_hz = {_floats(eq.edges_hz)}",
        "# centres_hz: " + ", ".join(f"{c:.3g}" for c in eq.centres_hz),
        f"gain = {_floats(eq.gain)}",
        f"phase_deg = {_floats(eq.phase_deg)}",
        "# posterior sd of Re, Im (G - 1) per band: " + ", ".join(f"({a:.3f}, {b:.3f})" for a, b in sd),
        "",
        "[equalizer.fit]",
        f"n_bands = {st.n_bands}",
        f"lo_hz = {st.lo_hz!r}",
        f"hi_hz = {st.hi_hz!r}",
        f"prior_sd = {st.prior_sd!r}",
        f'objective = "{st.objective}"  # band: its own band; speeds: D1 as each target speed sees it',
    ]
    if st.split is not None:
        lines.append(
            f"split = {json.dumps(st.split)}  # each band cut to at most v / L Hz (geometry: the model's bogie spacing)"
        )
    lines += [
        f"r_fit_before = {fit.r_fit_before!r}",
        f"r_fit_after = {fit.r_fit_after!r}",
        f'holdout = "{fit.holdout}"  # held-out points: the calibration\'s windows, or folds along the run',
        f"r_holdout_before = {fit.r_holdout_before!r}",
        f"r_holdout_after = {fit.r_holdout_after!r}",
    ]
    return lines


def load_equalizer(path: Path | None) -> Equalizer | None:
    """The ``[equalizer]`` table of a VEHICLE.toml (None: no file, or no such table)."""
    if path is None:
        return None
    doc = _read_toml(path)
    table = doc.get("equalizer")
    if table is None:
        return None
    if not isinstance(table, dict):
        raise ConfigError("equalizer must be a table ([equalizer])", file=path)
    version = table.get("version")
    if version != EQUALIZER_VERSION:
        raise ConfigError(
            f"[equalizer] version {version!r}: this trackforce reads version {EQUALIZER_VERSION}", file=path
        )
    missing = [k for k in ("edges_hz", "gain", "phase_deg") if k not in table]
    if missing:
        raise ConfigError(f"[equalizer] lacks {', '.join(missing)}", file=path)
    try:
        values = {k: tuple(float(v) for v in table[k]) for k in ("edges_hz", "gain", "phase_deg")}
    except (TypeError, ValueError):
        raise ConfigError(
            "[equalizer] edges_hz, gain, phase_deg must be lists of numbers", file=path
        ) from None
    try:
        return Equalizer(values["edges_hz"], values["gain"], values["phase_deg"])
    except ParameterError as exc:
        raise ParameterError(exc.problem, file=path) from None


def equalizer_summary(fit: EqualizerFit) -> str:
    """Two lines for the calibrate command: G per band and the held-out check."""
    eq = fit.equalizer
    bands = ", ".join(
        f"{c:.3g} Hz {g:.2f}/{p:+.0f} deg"
        for c, g, p in zip(eq.centres_hz, eq.gain, eq.phase_deg, strict=True)
    )
    return (
        f"equalizer ({fit.settings.label()}): {bands}\n"
        f"  R fitted points {fit.r_fit_before:.4f} -> {fit.r_fit_after:.4f}, held out ({fit.holdout}) "
        f"{fit.r_holdout_before:.4f} -> {fit.r_holdout_after:.4f}"
    )


def write_vehicle(result: CalibrationResult, run_dir: Path | Sequence[Path], out: Path) -> Path:
    return atomic.write_text(out, vehicle_toml(result, run_dir, out))
