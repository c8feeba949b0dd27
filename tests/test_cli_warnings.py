"""A stage's warning reaches the user as one ``warning:`` line (trackforce/cli.py)."""

from __future__ import annotations

import warnings

import pytest

from trackforce.cli import _user_errors


def test_a_stage_user_warning_is_one_warning_line_without_python_source(
    capsys: pytest.CaptureFixture[str],
) -> None:
    @_user_errors
    def stage() -> int:
        warnings.warn("runs/a: no tacho or odometer: distance integrated from speed", stacklevel=2)
        return 7

    assert stage() == 7
    assert (
        capsys.readouterr().err == "warning: runs/a: no tacho or odometer: distance integrated from speed\n"
    )


def test_other_warning_categories_are_left_to_python(capsys: pytest.CaptureFixture[str]) -> None:
    @_user_errors
    def stage() -> None:
        warnings.warn("overflow in exp", RuntimeWarning, stacklevel=1)

    with pytest.warns(RuntimeWarning, match="overflow in exp"):
        stage()
    assert capsys.readouterr().err == ""
