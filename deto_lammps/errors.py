"""The package's one error for bad input, importable from every layer."""


class CaseError(ValueError):
    """A case that cannot be run as written; the message names the key, the value and what is allowed."""
