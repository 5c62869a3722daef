"""The ``deto`` console script: signals held first (runtime/early_signals.py), then the command line."""


def entry() -> int:
    from deto_lammps.runtime import early_signals

    early_signals.hold()
    from deto_lammps.cli.dispatch import entry as cli_entry

    return cli_entry()
