"""The ``deto`` console script: signals held first (early_signals.py), then the command line."""


def entry() -> int:
    from . import early_signals

    early_signals.hold()
    from .cli import entry as cli_entry

    return cli_entry()
