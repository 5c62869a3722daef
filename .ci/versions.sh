#!/usr/bin/env bash
# The LAMMPS version matrix (docs/developer/lammps.md, "Versions"), run by .ci/run after the
# README's test command, from the repository root with the main venv (.venv, the newest wheel)
# in place:
#   1. every older PyPI lammps wheel in a venv of its own: the tests marked `versions` (the
#      quick case's recorded history, plugin laws against Newton, exports run by that wheel's
#      lmp serial and on 2 ranks, a resume, the build checks);
#   2. Debian's LAMMPS (apt, as root; bookworm: 6 Jan 2022): the export tests run by its lmp, serial and
#      under its mpirun -n 2, from the main venv; and its python3-lammps as a site's own LAMMPS
#      module (a venv with --system-site-packages that pip leaves it in), with the same tests.
# Where apt cannot install Debian's packages, part 2 is skipped with the reason.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
MAIN_MPIEXEC=$ROOT/.venv/bin/mpiexec  # MPICH's launcher also starts the older wheels' bundled MPICH
WHEELS="2022.6.23.4.0 2023.8.2.3.1 2024.8.29.3.0"
if [ -n "${DETO_MATRIX_DIR:-}" ]; then
  MATRIX=$DETO_MATRIX_DIR
else  # a folder of its own, removed when the matrix ends (one venv per wheel)
  MATRIX=$(mktemp -d)
  trap 'rm -rf "$MATRIX"' EXIT
fi
export OMP_NUM_THREADS=1

for wheel in $WHEELS; do
  echo "ci: LAMMPS wheel $wheel"
  venv=$MATRIX/lammps-$wheel
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q "lammps==$wheel"
  # the product and its test extra, keeping this venv's lammps (it satisfies lammps>=2021.9.29)
  "$venv/bin/pip" install -q -e ".[test]"
  "$venv/bin/python" - "$wheel" <<'EOF' || { echo "ci: pip replaced lammps $wheel"; exit 1; }
import sys
import lammps
year, month, day = (int(v) for v in sys.argv[1].split(".")[:3])
assert lammps.__version__ == year * 10000 + month * 100 + day, (lammps.__version__, sys.argv[1])
EOF
  DETO_LAMMPS_CACHE=$MATRIX/cache-$wheel DETO_TEST_MPIEXEC=$MAIN_MPIEXEC \
    "$venv/bin/python" -m pytest -q -m versions -p no:cacheprovider
done

if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null && apt-get update -qq >/dev/null 2>&1 \
   && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq lammps python3-lammps liblammps-dev openmpi-bin >/dev/null 2>&1; then
  export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1  # Open MPI refuses root without them
  echo "ci: Debian's LAMMPS $(dpkg-query -W -f '${Version}' lammps): exports on its lmp, serial and mpirun -n 2"
  DETO_TEST_LMP=/usr/bin/lmp DETO_TEST_MPIEXEC=/usr/bin/mpirun \
    "$ROOT/.venv/bin/python" -m pytest -q -p no:cacheprovider tests/test_export.py tests/test_loaded_supports.py
  echo "ci: Debian's python3-lammps as a site LAMMPS module"
  site=$MATRIX/site-debian
  /usr/bin/python3 -m venv --system-site-packages "$site"
  "$site/bin/pip" install -q -e ".[test]"
  "$site/bin/python" -c "import lammps; assert lammps.__file__.startswith('/usr/lib/python3/'), lammps.__file__" \
    || { echo "ci: pip pulled the lammps wheel over Debian's python3-lammps"; exit 1; }
  DETO_LAMMPS_CACHE=$MATRIX/cache-debian DETO_TEST_SITE_PYTHON=$site/bin/python \
    DETO_TEST_LMP=/usr/bin/lmp DETO_TEST_MPIEXEC=/usr/bin/mpirun "$site/bin/python" -m pytest -q -m versions -p no:cacheprovider
else
  echo "ci: Debian's lammps packages cannot be installed here (not root, no apt, or apt failed): the Debian part of the version matrix is skipped"
fi
