"""Exceptions raised by the drivers."""


class DriverError(Exception):
    """Base of every driver error."""


class CommandRejected(DriverError):
    """A command was malformed (wrong joints, non-finite values) and was dropped."""


class NotConnectedError(DriverError, ConnectionError):
    """The driver was used before ``connect()`` or after ``disconnect()``."""


class MalformedMessage(DriverError):
    """Bytes on the bus that are not the message they claim to be."""


class DriverLost(DriverError, ConnectionError):
    """The driver stopped answering (its token vanished or its states stopped)."""


class ArmBusy(DriverError):
    """Another controller holds the arm: the driver takes commands from one at a time."""
