"""Exceptions raised by the drivers."""


class DriverError(Exception):
    """Base of every driver error."""


class CommandRejected(DriverError):
    """A command was malformed (wrong joints, non-finite values) and was dropped."""


class NotConnectedError(DriverError, ConnectionError):
    """The driver was used before ``connect()`` or after ``disconnect()``."""
