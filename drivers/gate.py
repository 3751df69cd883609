"""Which commands may reach the robot: stale, duplicate and out-of-order ones are dropped."""

from __future__ import annotations

from .protocol import Attachment


class CommandGate:
    """Admits a command only if it is fresh and newer than the last one from its source.

    Sequence numbers are tracked per publisher GID, so a restarted controller (a new GID)
    starts afresh while a replayed or delayed sample of the old one is refused.

    Args:
        max_age_s: oldest source timestamp accepted [s].
    """

    def __init__(self, max_age_s: float) -> None:
        self.max_age_ns = int(max_age_s * 1e9)
        self._last: dict[bytes, int] = {}

    def admit(self, att: Attachment, now_ns: int) -> str | None:
        """None when admitted, else why not ("duplicate", "out-of-order", "stale")."""
        last = self._last.get(att.gid)
        if last is not None and att.sequence == last:
            return "duplicate"
        if last is not None and att.sequence < last:
            return "out-of-order"
        if now_ns - att.stamp_ns > self.max_age_ns:
            return "stale"
        self._last[att.gid] = att.sequence
        return None
