"""The watchdog's rule, against its specification: silence past the motion, handover, absence."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.watchdog import hold_reason

times = st.floats(0.0, 10.0, allow_nan=False)


@given(
    silent=times,
    due=times,
    window=st.floats(0.01, 1.0),
    handover=st.booleans(),
    present=st.booleans(),
)
def test_the_reason_follows_the_rule(silent, due, window, handover, present) -> None:
    """Silence past due + window is first; then a handover; then a controller gone; else go on."""
    expected = (
        "no command"
        if silent > due + window
        else "handover"
        if handover
        else None
        if present
        else "controller gone"
    )
    assert hold_reason(silent, due, window, handover, present) == expected


@pytest.mark.parametrize(
    ("silent", "due", "reason"),
    [
        (0.129, 0.08, None),
        (0.131, 0.08, "no command"),
        (1.549, 1.5, None),
        (1.551, 1.5, "no command"),
    ],
)
def test_a_trajectory_is_not_silence_until_its_end_and_the_window(silent, due, reason) -> None:
    """A 1.5 s trajectory with a 50 ms window is not held at 1.549 s; at 1.551 s it is."""
    assert hold_reason(silent, due, 0.05, False, True) == reason


def test_exactly_at_the_window_the_arm_still_goes_on() -> None:
    """The window is inclusive: silence of exactly due + window is not yet silence."""
    assert hold_reason(0.25, 0.125, 0.125, False, True) is None
    assert hold_reason(0.0, 0.0, 0.05, True, True) == "handover"
    assert hold_reason(0.0, 0.0, 0.05, False, False) == "controller gone"
