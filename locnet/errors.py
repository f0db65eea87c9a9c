"""The exception locnet raises for bad input."""


class InputError(ValueError):
    """Bad input to LocNet (a scan's arrays, a weights file): the message says what is wrong, and where."""
