"""Exceptions raised by the twin; each message is one line naming the field and value."""


class TwinError(Exception):
    """Base of every twin error."""


class SceneRejected(TwinError):
    """The scene is valid JSON but physically impossible (penetration, out of reach, ...)."""


class UnreachableError(TwinError):
    """No joint configuration within the limits reaches the requested pose."""


class OptionError(TwinError):
    """A command-line option's value that cannot be used (named with the option)."""


class JointStateError(TwinError):
    """A joint state names an unknown joint or holds a value outside the limits."""
