"""The driver's watchdog: when the arm must stop where it is.

Kept apart from the server's plumbing so that the rule is one small function with its tests.
"""

from __future__ import annotations


def hold_reason(
    silent_s: float, due_s: float, window_s: float, handover: bool, present: bool
) -> str | None:
    """Why the arm must hold now, or None while it may go on.

    Args:
        silent_s: time since the last admitted command [s].
        due_s: how long that command's motion lasts (a trajectory's end) [s].
        window_s: the watchdog's window past it [s].
        handover: the arm passed to another controller since the last check.
        present: a controller holds the arm (its tokens are alive).

    Returns:
        "no command" once the controller has been silent past its motion and the window,
        else "handover" at a change of controller, else "controller gone" without one.
    """
    if silent_s > due_s + window_s:
        return "no command"
    if handover:
        return "handover"
    if not present:
        return "controller gone"
    return None
