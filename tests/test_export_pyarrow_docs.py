"""docs/export.md's pyarrow example, run as written there: it reads the partition
keys as text, so filtering on a track name works (pyarrow's own
``partitioning="hive"`` guesses an integer from ``track=1`` and refuses
``ds.field("track") == "1"``)."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.dataset as ds
import pytest

from trackforce.stages.export import export_campaign

DOC = Path(__file__).resolve().parents[1] / "docs" / "export.md"


def test_the_docs_pyarrow_example_filters_a_track_by_its_name(campaign: Path, tmp_path: Path) -> None:
    out = tmp_path / "dataset"
    export_campaign(campaign, out)
    code = DOC.read_text().split("```python pyarrow")[1].split("```")[0]
    scope: dict = {}
    exec(code.replace("DATASET", str(out)), scope)  # noqa: S102 - the documentation's own example
    to_check, sections = scope["to_check"], scope["sections"]
    assert to_check.num_rows > 0
    assert set(to_check.column("status").to_pylist()) <= {"unconfirmed", "masked"}
    assert to_check.schema.field("track").type == pa.string() and set(
        to_check.column("track").to_pylist()
    ) == {"1"}
    assert sections.num_rows > 0 and sections.schema.field("line").type == pa.string()
    # what the example avoids: the guessed partitioning refuses the same filter
    guessed = ds.dataset(out / "defects", format="parquet", partitioning="hive")
    assert guessed.schema.field("track").type == pa.int32()
    with pytest.raises(pa.ArrowNotImplementedError):
        guessed.to_table(filter=ds.field("track") == "1")
