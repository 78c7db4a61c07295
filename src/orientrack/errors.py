"""The one exception type the public boundary raises for bad input."""


class OrientrackError(ValueError):
    """Bad input: the message says what was expected and what came (and names the file, if any)."""
