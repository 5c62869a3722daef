"""``python -m deto_lammps.cli``: a batch system's signals are held before the imports (see
runtime/early_signals.py), the cores shared between MPI ranks before numpy loads
(runtime/threads.py), then the command line runs."""

import sys

from deto_lammps.runtime import early_signals

early_signals.hold()

from deto_lammps.runtime import threads  # noqa: E402

threads.share_cores()

from deto_lammps.cli.common import quiet_on_closed_stdout  # noqa: E402
from deto_lammps.cli.dispatch import entry  # noqa: E402  (after the signals are held, before numpy)

sys.exit(quiet_on_closed_stdout(entry))
