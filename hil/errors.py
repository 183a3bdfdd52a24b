"""User-facing errors: the CLI prints them as one line (``--debug`` shows the traceback)."""


class HilError(Exception):
    """Base class for errors that are the user's input or environment, not a bug."""


class ContractError(HilError):
    """The DBC file is missing, unreadable, or breaks a rule of the bus contract."""


class BusOpenError(HilError):
    """A python-can bus could not be opened."""


class EncodeError(HilError):
    """Values could not be encoded into a frame (unknown message, missing or bad signal)."""


class InputFileError(HilError):
    """An input file (scenario, vehicle, drive record, PVS CSV) is missing or malformed.

    The message names the file and, where it applies, the line, row or key.
    """
