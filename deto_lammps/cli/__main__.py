"""``python -m deto_lammps.cli``: a batch system's signals are held before the imports (see
runtime/early_signals.py), then the command line runs."""

import sys

from deto_lammps.runtime import early_signals

early_signals.hold()

from deto_lammps.cli.dispatch import entry  # noqa: E402  (after the signals are held)

sys.exit(entry())
