"""The limit table: the shipped example file, its labelling, and the validator's refusals."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from schemas.errors import ConfigError
from schemas.limits import Severity, default_limits_path, load_limits, parse_limits


def _doc() -> dict:
    return tomllib.loads(default_limits_path().read_text())


def test_shipped_table_is_loud_about_being_example_values() -> None:
    text = default_limits_path().read_text()
    head = text[:1200]
    assert "EXAMPLE VALUES" in head and "NOT A STANDARD" in head
    assert "None of them is taken from" in head and "EN 13848-5" in head
    limits = load_limits()
    assert limits.example is True
    assert "not EN 13848-5" in limits.source
    assert limits.file == str(default_limits_path())


def test_speed_bands_severity_and_classes() -> None:
    limits = load_limits()
    assert [b.name for b in limits.speed_bands][:2] == ["V<=80", "80<V<=120"]
    assert limits.band_for(80.0).name == "V<=80"  # upper bound inclusive
    assert limits.band_for(80.01).name == "80<V<=120"
    assert limits.band_for(400.0).name == "V>230" and math.isinf(limits.speed_bands[-1].max_speed_kmh)
    assert limits.band_for(float("nan")).name == "V<=80"
    b = limits.band_for(150.0)
    assert b.severity(b.alert_mm - 0.01) is Severity.BELOW_ALERT
    assert b.severity(b.alert_mm) is Severity.ALERT
    assert b.severity(b.intervention_mm) is Severity.INTERVENTION
    assert b.severity(b.immediate_action_mm + 5) is Severity.IMMEDIATE_ACTION
    assert [s.rank for s in Severity] == [0, 1, 2, 3]
    assert limits.quality_class(b.sd_class_limits_mm[0], b) == "A"
    assert limits.quality_class(b.sd_class_limits_mm[0] + 1e-6, b) == "B"
    assert limits.quality_class(99.0, b) == "D"
    assert limits.quality_class(float("nan"), b) is None
    assert limits.line_speed_kmh("SYN-1 synthetic mixed line") == 160.0
    assert limits.line_speed_kmh("elsewhere") is None
    d = limits.to_dict()
    assert d["example"] is True and d["speed_bands"][-1]["max_speed_kmh"] == "inf"


def test_a_users_own_table_replaces_the_example(tmp_path: Path) -> None:
    text = default_limits_path().read_text().replace("example = true", "example = false")
    text = text.replace('source = "trackforce example values', 'source = "IM Rulebook 7 (test)')
    p = tmp_path / "mine.toml"
    p.write_text(text)
    limits = load_limits(p)
    assert limits.example is False and limits.source.startswith("IM Rulebook 7")


def _set(path: str, value):  # noqa: ANN202
    def edit(doc: dict) -> dict:
        node = doc
        keys = path.split(".")
        for k in keys[:-1]:
            node = node[int(k)] if isinstance(node, list) else node[k]
        last = keys[-1]
        if value is KeyError:
            del node[last]
        elif isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value
        return doc

    return edit


BAD = [
    (_set("schema", "other"), "expected 'trackforce.track_limits'"),
    (_set("version", 2), "reads version 1"),
    (_set("example", "yes"), "must be true or false"),
    (_set("source", ""), "where the values come from"),
    (_set("detection.threshold_mm", 0.0), "detection.threshold_mm = 0.0 must be > 0"),
    (_set("detection.threshold_mm", KeyError), "missing key 'threshold_mm'"),
    (_set("detection.min_separation_m", -1.0), "must be >= 0"),
    (_set("detection.lobe_ratio", 1.5), "lobe_ratio = 1.5 must be in [0, 1]"),
    (_set("sections.min_coverage_pct", 120.0), "must be in [0, 100]"),
    (_set("sections.classes", ["A"]), "must list >= 2 distinct names"),
    (_set("speed_bands.1.intervention_mm", 7.0), "does not hold"),
    (_set("speed_bands.1.max_speed_kmh", 60.0), "must exceed the previous band's 80.0"),
    (_set("speed_bands.0.sd_class_limits_mm", [1.0, 0.5, 2.0]), "ascending"),
    (_set("speed_bands.0.sd_class_limits_mm", [1.0, 2.0]), "must hold 3 ascending"),
    (_set("speed_bands.0.alert_mm", True), "must be a finite number"),
    (_set("speed_bands", []), "at least one speed band"),
    (_set("line_speeds", {"L": -5}), "line_speeds.L = -5.0 must be > 0"),
    (_set("colour", "red"), "unknown key(s) ['colour']"),
]


@pytest.mark.parametrize(("edit", "message"), BAD, ids=[m for _, m in BAD])
def test_bad_tables_are_refused_with_the_key_and_value(edit, message: str) -> None:  # noqa: ANN001
    with pytest.raises(ConfigError) as exc:
        parse_limits(edit(_doc()), file="limits.toml")
    assert message in str(exc.value)
    assert str(exc.value).startswith("limits.toml: ")


def test_unreadable_files_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="limit table not found"):
        load_limits(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("example = [")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        load_limits(bad)
    with pytest.raises(ConfigError, match="is a folder"):
        load_limits(tmp_path)
