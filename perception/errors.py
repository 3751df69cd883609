"""Exceptions raised by perception; each message is one line naming the file or field."""


class PerceptionError(Exception):
    """Base of every perception error."""


class SceneError(PerceptionError):
    """A scene description is malformed or names an impossible value."""


class NothingOnTable(PerceptionError):
    """The table was found and nothing stands on it (a cleared table is not a fault)."""
