"""The ``deto`` console script: signals held first (runtime/early_signals.py), the cores shared
between MPI ranks before numpy loads (runtime/threads.py), then the command line. A Ctrl-C at
any point of it, the imports included, ends in one line and exit status 130."""

import signal


def entry() -> int:
    try:
        from deto_lammps.runtime import early_signals

        early_signals.hold()
        from deto_lammps.runtime import threads

        threads.share_cores()
        from deto_lammps.cli.common import quiet_on_closed_stdout
        from deto_lammps.cli.dispatch import entry as cli_entry

        code = quiet_on_closed_stdout(cli_entry)
    except KeyboardInterrupt:
        from deto_lammps.runtime.early_signals import interrupted

        return interrupted()
    # the command is done: a Ctrl-C while the interpreter shuts down (atexit, MPI) ends it at
    # once rather than as a traceback from an exit handler
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    return code
