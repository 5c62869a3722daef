"""``python -m deto_lammps.cli``: the ``deto`` console script (``deto_lammps.console``): a batch
system's signals held before the imports, the cores shared between MPI ranks before numpy
loads, a Ctrl-C at any point ended in one line, then the command line runs."""

import sys

from deto_lammps.console import entry

sys.exit(entry())
