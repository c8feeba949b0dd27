"""Raw-file writers of the simulator, one per format, and the channel map
each one needs.  Files are written the way a DAQ would write them:

- csv: comma separator, header row, one row per sample; GNSS columns
  (GPS_Time, LAT, LON) filled only on the rows of a fix; dropouts are empty
  cells.  csv-eu: the same with ';' and decimal comma.
- tdms: group "IWS" (Time, forces, speed, pulses, temperature; also
  wf_increment / wf_start_offset properties) and group "GPS" with its own
  GPS_Time channel at 10 Hz.
- mdf4: two channel groups, "IWS" at 1 kHz and "GPS" at 10 Hz, each with its
  own time master channel; transposed-deflate compressed.
- mcap: JSON messages; "/iws" one message per sample with field names as
  columns (null = dropout), "/gnss" foxglove.LocationFix at 10 Hz; log time
  = publish time = sample time [ns from the start of the recording].
"""

from __future__ import annotations

import io
import json
from datetime import UTC
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

RAW_NAME = {
    "csv": "recording.csv",
    "csv-eu": "recording.csv",
    "tdms": "recording.tdms",
    "mdf4": "recording.mf4",
    "mcap": "recording.mcap",
}

# DAQ column names of the canonical channels
COLUMN = {"Q_fR": "QFR", "Q_fL": "QFL", "Q_rR": "QRR", "Q_rL": "QRL"}
FORCE_DECIMALS = 3  # kN -> 1 N resolution
CSV_COLUMNS = ("Time", "QFR", "QFL", "QRR", "QRL", "V", "PULSES", "TEMP", "GPS_Time", "LAT", "LON")


def _nullable(x: np.ndarray, decimals: int) -> pa.Array:
    return pa.array(np.round(x, decimals), type=pa.float64(), from_pandas=True)  # NaN -> null


def _csv_table(data) -> pa.Table:
    n = data.t_s.size
    gnss_rows = np.searchsorted(data.t_s, data.gnss_t_s)

    def sparse(values: np.ndarray, decimals: int) -> pa.Array:
        full = np.full(n, np.nan)
        full[gnss_rows] = np.round(values, decimals)
        return pa.array(full, type=pa.float64(), from_pandas=True)

    cols = {
        "Time": pa.array(np.round(data.t_s, 6)),
        **{COLUMN[k]: _nullable(data.forces_kn[k], FORCE_DECIMALS) for k in COLUMN},
        "V": pa.array(np.round(data.v_kmh, 2)),
        "PULSES": pa.array(data.pulses),
        "TEMP": pa.array(np.round(data.temp_c, 2)),
        "GPS_Time": sparse(data.gnss_t_s, 6),
        "LAT": sparse(data.lat_deg, 8),
        "LON": sparse(data.lon_deg, 8),
    }
    return pa.table({c: cols[c] for c in CSV_COLUMNS})


def write_csv(path: Path, data, *, eu: bool = False) -> None:
    """One row per sample; empty cells for dropouts and between GNSS fixes."""
    table = _csv_table(data)
    sep = ";" if eu else ","
    buf = io.BytesIO()
    pacsv.write_csv(table, buf, pacsv.WriteOptions(include_header=False, delimiter=sep, quoting_style="none"))
    body = buf.getvalue()
    if eu:
        # all cells are numbers: the only '.' are decimal points
        body = body.replace(b".", b",")
    with open(path, "wb") as f:
        f.write((sep.join(table.column_names) + "\n").encode())
        f.write(body)


def write_tdms(path: Path, data) -> None:
    from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter

    fs = data.config.sample_rate_hz
    wf = {"wf_increment": 1.0 / fs, "wf_start_offset": 0.0, "wf_samples": int(data.t_s.size)}
    root = RootObject(
        properties={
            "name": "trackforce synthetic TRV run",
            "generator": "samples.simulate",
            "seed": int(data.config.seed),
        }
    )
    iws = GroupObject(
        "IWS", properties={"description": "instrumented wheelset, leading bogie", "rate_hz": fs}
    )
    gps = GroupObject("GPS", properties={"description": "GNSS receiver", "rate_hz": data.config.gnss_rate_hz})
    chans = [ChannelObject("IWS", "Time", data.t_s.astype(np.float64), properties={"unit_string": "s", **wf})]
    for k, col in COLUMN.items():
        chans.append(
            ChannelObject(
                "IWS",
                col,
                data.forces_kn[k].astype(np.float32),
                properties={"unit_string": "kN", **wf},
            )
        )
    chans.append(
        ChannelObject("IWS", "V", data.v_kmh.astype(np.float32), properties={"unit_string": "km/h", **wf})
    )
    chans.append(
        ChannelObject(
            "IWS",
            "PULSES",
            data.pulses.astype(np.int32),
            properties={"unit_string": "pulses", **wf},
        )
    )
    chans.append(
        ChannelObject("IWS", "TEMP", data.temp_c.astype(np.float32), properties={"unit_string": "degC", **wf})
    )
    chans.append(
        ChannelObject("GPS", "GPS_Time", data.gnss_t_s.astype(np.float64), properties={"unit_string": "s"})
    )
    chans.append(ChannelObject("GPS", "LAT", data.lat_deg, properties={"unit_string": "deg"}))
    chans.append(ChannelObject("GPS", "LON", data.lon_deg, properties={"unit_string": "deg"}))
    with TdmsWriter(str(path)) as w:
        w.write_segment([root, iws, gps, *chans])


def write_mdf4(path: Path, data) -> None:
    from datetime import datetime

    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    mdf.header.start_time = datetime.fromisoformat(data.config.date + "T08:00:00").replace(tzinfo=UTC)
    t = data.t_s
    sigs = [Signal(data.forces_kn[k].astype(np.float32), t, name=col, unit="kN") for k, col in COLUMN.items()]
    sigs.append(Signal(data.v_kmh.astype(np.float32), t, name="V", unit="km/h"))
    sigs.append(Signal(data.pulses.astype(np.int32), t, name="PULSES", unit="pulses"))
    sigs.append(Signal(data.temp_c.astype(np.float32), t, name="TEMP", unit="degC"))
    mdf.append(sigs, acq_name="IWS", comment="instrumented wheelset, leading bogie")
    g = data.gnss_t_s
    mdf.append(
        [
            Signal(data.lat_deg, g, name="LAT", unit="deg"),
            Signal(data.lon_deg, g, name="LON", unit="deg"),
        ],
        acq_name="GPS",
        comment="GNSS receiver",
    )
    # a history block with the run's own time (asammdf would stamp "now"),
    # so that the same config gives the same bytes
    from asammdf.blocks.v4_blocks import FileHistory

    fh = FileHistory()
    fh.abs_time = int(mdf.header.start_time.timestamp()) * 1_000_000_000
    fh.tz_offset = 0
    fh.daylight_save_time = 0
    fh.comment = (
        "<FHcomment><TX>created by trackforce samples.simulate</TX>"
        "<tool_id>samples.simulate</tool_id><tool_vendor>trackforce</tool_vendor>"
        "<tool_version>1</tool_version></FHcomment>"
    )
    inner = getattr(mdf, "_mdf", mdf)
    inner.file_history.append(fh)
    with open(path, "wb") as f:
        mdf.save(f, overwrite=True, compression=2, add_history_block=False)
    mdf.close()


IWS_SCHEMA = {
    "title": "trackforce.sim.IwsSample",
    "description": "one 1 kHz sample of the IWS DAQ; null = dropout",
    "type": "object",
    "properties": {
        **{col: {"type": ["number", "null"], "unit": "kN"} for col in COLUMN.values()},
        "V": {"type": "number", "unit": "km/h"},
        "PULSES": {"type": "integer", "unit": "pulses"},
        "TEMP": {"type": "number", "unit": "degC"},
    },
}
LOCATION_FIX_SCHEMA = {
    "title": "foxglove.LocationFix",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
        },
        "frame_id": {"type": "string"},
        "latitude": {"type": "number"},
        "longitude": {"type": "number"},
        "altitude": {"type": "number"},
        "position_covariance": {
            "type": "array",
            "items": {"type": "number"},
            "minItems": 9,
            "maxItems": 9,
        },
        "position_covariance_type": {"type": "integer"},
    },
}


def _fmt(values: np.ndarray, spec: str) -> list[str]:
    out = np.char.mod(spec, values).astype(object)
    out[~np.isfinite(values)] = "null"
    return out.tolist()


def write_mcap(path: Path, data) -> None:
    from mcap.writer import CompressionType, Writer

    t_ns = np.round(data.t_s * 1e9).astype(np.int64)
    cols = [_fmt(data.forces_kn[k], "%.3f") for k in COLUMN]
    v = _fmt(data.v_kmh, "%.2f")
    temp = _fmt(data.temp_c, "%.2f")
    pulses = data.pulses.tolist()
    names = list(COLUMN.values())
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="trackforce samples.simulate")
        sid = w.register_schema("trackforce.sim.IwsSample", "jsonschema", json.dumps(IWS_SCHEMA).encode())
        cid = w.register_channel("/iws", "json", sid, metadata={"rate_hz": str(data.config.sample_rate_hz)})
        gsid = w.register_schema(
            "foxglove.LocationFix", "jsonschema", json.dumps(LOCATION_FIX_SCHEMA).encode()
        )
        gcid = w.register_channel("/gnss", "json", gsid, metadata={"rate_hz": str(data.config.gnss_rate_hz)})
        g_ns = np.round(data.gnss_t_s * 1e9).astype(np.int64)
        cov = data.truth["sensor_errors"]["gnss_noise_m"] ** 2
        gnss_msgs = [
            (
                int(tn),
                json.dumps(
                    {
                        "timestamp": {
                            "sec": int(tn // 1_000_000_000),
                            "nsec": int(tn % 1_000_000_000),
                        },
                        "frame_id": "gnss",
                        "latitude": round(float(la), 8),
                        "longitude": round(float(lo), 8),
                        "altitude": 0.0,
                        "position_covariance": [cov, 0, 0, 0, cov, 0, 0, 0, 4 * cov],
                        "position_covariance_type": 2 if cov > 0 else 0,
                    },
                    separators=(",", ":"),
                ).encode(),
            )
            for tn, la, lo in zip(g_ns, data.lat_deg, data.lon_deg, strict=True)
        ]
        gi = 0
        tl = t_ns.tolist()
        for i, tn in enumerate(tl):
            while gi < len(gnss_msgs) and gnss_msgs[gi][0] <= tn:
                w.add_message(gcid, gnss_msgs[gi][0], gnss_msgs[gi][1], gnss_msgs[gi][0], gi)
                gi += 1
            msg = (
                f'{{"{names[0]}":{cols[0][i]},"{names[1]}":{cols[1][i]},"{names[2]}":{cols[2][i]},'
                f'"{names[3]}":{cols[3][i]},"V":{v[i]},"PULSES":{pulses[i]},"TEMP":{temp[i]}}}'
            )
            w.add_message(cid, tn, msg.encode(), tn, i)
        for tn, m in gnss_msgs[gi:]:
            w.add_message(gcid, tn, m, tn, gi)
            gi += 1
        w.finish()


def write_raw(path: Path, data) -> None:
    fmt = data.config.format
    if fmt == "csv":
        write_csv(path, data)
    elif fmt == "csv-eu":
        write_csv(path, data, eu=True)
    elif fmt == "tdms":
        write_tdms(path, data)
    elif fmt == "mdf4":
        write_mdf4(path, data)
    elif fmt == "mcap":
        write_mcap(path, data)
    else:  # validated before; kept as a guard
        raise ValueError(f"format = {fmt!r} has no writer")


def write_reference(path: Path, data) -> None:
    """The optical TG: KM [km], LL_L, LL_R [mm], one row per 0.25 m, in travel order."""
    table = pa.table(
        {
            "KM": pa.array(np.round(data.ref_km, 6)),
            "LL_L": pa.array(np.round(data.ref_left_mm, 3)),
            "LL_R": pa.array(np.round(data.ref_right_mm, 3)),
        }
    )
    buf = io.BytesIO()
    pacsv.write_csv(table, buf, pacsv.WriteOptions(include_header=False, quoting_style="none"))
    with open(path, "wb") as f:
        f.write(b"KM,LL_L,LL_R\n")
        f.write(buf.getvalue())


#: the vehicle each simulator family simulates, as the channel map (and run.json) names it
VEHICLE_NAME = {
    "a": "Manchester benchmark coach",
    "b": "world B heavy intercity coach",
    "c": "world C light EMU trailer car",
}


def _toml_str(s: str) -> str:
    return json.dumps(s)  # a JSON string is a valid TOML basic string


def channel_map(data, raw_name: str, reference_name: str) -> str:
    """The channel map (DESIGN.md format) that reads ``raw_name``."""
    cfg = data.config
    fmt = cfg.format
    tacho = (
        f'tacho = {{ column = "PULSES", pulses_per_rev = {cfg.pulses_per_rev}, '
        f"wheel_diameter_m = {cfg.wheel_diameter_nominal_m} }}"
    )
    lines = [
        f"# trackforce channel map for {raw_name}, written by samples.simulate",
        f"# (seed {cfg.seed}, {cfg.speed_kmh:g} km/h, {cfg.length_km:g} km, spectrum {cfg.spectrum}).",
        "# Forces of the leading bogie: f = front wheelset, r = rear; R/L = right/left wheel.",
        "# wheel_diameter_m is the NOMINAL diameter; the true one is in truth.json.",
        "",
        "[source]",
    ]
    gnss_extra = ""
    if fmt in ("csv", "csv-eu"):
        lines += ['format = "csv"', 'time = { column = "Time", unit = "s" }']
        if fmt == "csv-eu":
            lines += ['delimiter = ";"', 'decimal = ","']
        lines += ["# GNSS columns are filled only on the rows of a 10 Hz fix (own time column GPS_Time)."]
        gnss_extra = ', time = "GPS_Time"'
        lat_col, lon_col = "LAT", "LON"
    elif fmt == "tdms":
        lines += [
            'format = "tdms"',
            'group = "IWS"',
            'time = { column = "Time", unit = "s" }',
            "# IWS channels also carry wf_increment / wf_start_offset; the Time channel is authoritative.",
        ]
        gnss_extra = ', group = "GPS", time = "GPS_Time"'
        lat_col, lon_col = "LAT", "LON"
    elif fmt == "mdf4":
        lines += [
            'format = "mdf4"',
            "# time: each channel group's master channel [s]; IWS group at 1 kHz, GPS group at 10 Hz",
            'group = "IWS"',
        ]
        gnss_extra = ', group = "GPS"'
        lat_col, lon_col = "LAT", "LON"
    else:  # mcap
        lines += [
            'format = "mcap"',
            'topic = "/iws"',
            "# time: message log time [ns from the start]; one JSON message per 1 kHz sample,",
            "# fields QFR QFL QRR QRL V PULSES TEMP; null = dropout. GNSS: /gnss foxglove.LocationFix.",
        ]
        gnss_extra = ', topic = "/gnss"'
        lat_col, lon_col = "latitude", "longitude"
    sign = 1.0 if cfg.direction == "increasing" else -1.0
    notes = f"synthetic run: seed {cfg.seed}, {cfg.speed_kmh:g} km/h, spectrum {cfg.spectrum}; see truth.json"
    lines += [
        "",
        "[channels]",
        *(f'{k} = {{ column = "{c}", unit = "kN" }}' for k, c in COLUMN.items()),
        'speed = { column = "V", unit = "km/h" }',
        tacho,
        f'lat = {{ column = "{lat_col}", unit = "deg"{gnss_extra} }}',
        f'lon = {{ column = "{lon_col}", unit = "deg"{gnss_extra} }}',
        "# unmapped and kept by ingest: TEMP (axlebox temperature, degC)",
        "",
        "[run]",
        f"line = {_toml_str(cfg.line)}",
        f"track = {_toml_str(cfg.track)}",
        f'direction = "{cfg.direction}"',
        f"start_chainage_m = {float(cfg.start_chainage_m)!r}",
        "# the leading (instrumented) bogie centre is this far ahead of the TG measuring point",
        f"iws_offset_m = {float(cfg.iws_offset_m)!r}",
        f'date = "{cfg.date}"',
        f'vehicle = "{VEHICLE_NAME[cfg.world]} (synthetic, samples.simulate '
        f'v{data.truth["generator"]["version"]})"',
        "notes = " + _toml_str(notes),
        "",
        "[reference]",
        f"file = {_toml_str(reference_name)}",
        'format = "csv"',
        "# one row per 0.25 m of odometer chainage, in travel order"
        + (" (KM decreasing)" if sign < 0 else ""),
        'chainage = { column = "KM", unit = "km" }',
        'left = { column = "LL_L", unit = "mm" }',
        'right = { column = "LL_R", unit = "mm" }',
        "",
    ]
    return "\n".join(lines)
