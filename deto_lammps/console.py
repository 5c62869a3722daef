"""The ``deto`` console script: signals held first (runtime/early_signals.py), the cores shared
between MPI ranks before numpy loads (runtime/threads.py), then the command line."""


def entry() -> int:
    from deto_lammps.runtime import early_signals

    early_signals.hold()
    from deto_lammps.runtime import threads

    threads.share_cores()
    from deto_lammps.cli.common import quiet_on_closed_stdout
    from deto_lammps.cli.dispatch import entry as cli_entry

    return quiet_on_closed_stdout(cli_entry)
