"""Which commands may reach the robot: stale, future, duplicate and out-of-order ones are dropped.

The gate trusts nothing a sample says about itself. A stamp too far in the future is dropped as
well as one too old (a stamp an hour ahead would otherwise never turn stale), and a sequence
number far ahead of the last one is dropped without being remembered: one forged sample carrying
2^62 must not make every later command look out of order.
"""

from __future__ import annotations

from .protocol import Attachment

#: How far ahead of the last admitted sequence number (-1 before the first) a command may jump.
#: A controller numbers its commands 1, 2, 3, ... as rmw_zenoh's publishers do; a gap means
#: samples were lost, which a reliable link makes rare and short.
MAX_SEQUENCE_JUMP = 100


class CommandGate:
    """Admits a command only if it is fresh and newer than the last one from its source.

    Sequence numbers are tracked per (session, publisher GID): the server keys them by the
    zenoh session of the controller that holds the arm, so a new holder starts afresh while a
    replayed or delayed sample of the old one is refused.

    Args:
        max_age_s: oldest source timestamp accepted [s].
        max_future_s: newest source timestamp accepted, ahead of this clock [s].
    """

    def __init__(self, max_age_s: float, max_future_s: float = 0.1) -> None:
        self.max_age_ns = int(max_age_s * 1e9)
        self.max_future_ns = int(max_future_s * 1e9)
        self._last: dict[tuple[str, bytes], int] = {}

    def admit(self, att: Attachment, now_ns: int, session: str = "") -> str | None:
        """None when admitted, else why not.

        The reasons: "duplicate", "out-of-order", "sequence-jump", "stale", "future".
        """
        key = (session, att.gid)
        last = self._last.get(key, -1)  # rmw_zenoh numbers from 1, some publishers from 0
        if att.sequence == last:
            return "duplicate"
        if att.sequence < last:
            return "out-of-order"
        if att.sequence > last + MAX_SEQUENCE_JUMP:
            return "sequence-jump"
        if now_ns - att.stamp_ns > self.max_age_ns:
            return "stale"
        if att.stamp_ns - now_ns > self.max_future_ns:
            return "future"
        self._last[key] = att.sequence
        return None

    def forget(self, session: str) -> None:
        """Drop what is known of a session's sequences (its controller left)."""
        for key in [k for k in self._last if k[0] == session]:
            del self._last[key]
