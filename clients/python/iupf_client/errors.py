"""The client's exceptions: one base class, bad input split into values and types."""


class IupfError(Exception):
    """Base class of every exception this package raises on purpose."""


class InputError(IupfError):
    """Vehicle states from Python that cannot be sent; nothing was sent.

    ``where`` names the offending item (``"vehicles[2].state[1]"``, ``"host_id"``).
    """

    def __init__(self, where: str, problem: str):
        super().__init__(f"{where}: {problem}")
        self.where = where
        self.problem = problem


class InvalidValueError(InputError, ValueError):
    """A value of the right type but not acceptable: NaN, out of range, unknown style name,
    wrong length, duplicate id, too many vehicles, host missing."""


class InvalidTypeError(InputError, TypeError):
    """A value of the wrong type (a string for a number, a float for an id, ...)."""


class RecordingError(IupfError):
    """A recording or an exported file that cannot be read or converted (missing file or
    column, malformed line, unsupported content); the message starts with the file (and
    line) and says what is wrong. Nothing is written for it."""


class IpcError(IupfError):
    """Setting up or using an iceoryx2 port failed (the text says which and why)."""


class LayoutMismatchError(IupfError):
    """A received sample's layout version is not this client's ``LAYOUT_VERSION``: the
    host and this client were built from different wire definitions."""
