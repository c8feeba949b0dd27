"""Rerun 0.41's timelines are integers without a unit: the replay's x axes read
``#12 010 500``, chainage in mm.  Every plot along the line says so in its name
(read back from a written file's blueprint), the main one with how to read it."""

from __future__ import annotations

from pathlib import Path

from rerun.chunk import RrdReader

from viz.replay import blueprint, sinks


def test_every_plot_along_the_line_names_its_x_axis_chainage_in_mm(tmp_path: Path) -> None:
    out = tmp_path / "layout.rrd"
    with sinks.rrd_file(out, ["run"], blueprint.blueprint("D1")):
        pass
    reader = RrdReader(out)
    views: dict[str, dict[str, object]] = {}
    for c in reader.stream(store=reader.blueprints()[0]):
        if c.entity_path.startswith("/view/"):
            b = c.to_record_batch()
            view = views.setdefault(c.entity_path.split("/")[2], {})
            for n in b.schema.names:
                if ":" in n:
                    view[n] = b.column(n).to_pylist()[-1]
    plots = [
        str(v["ViewBlueprint:display_name"][0])  # type: ignore[index]
        for v in views.values()
        if v.get("ViewBlueprint:class_identifier") == ["TimeSeries"]
    ]
    assert len(plots) == 6 and all("x: chainage mm" in p for p in plots), plots
    (main,) = [p for p in plots if p.startswith("Longitudinal level D1")]
    assert "#12 010 500 = km 12+010.5" in main
