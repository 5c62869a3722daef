#!/usr/bin/env bash
# Builds the wheels of PETSc and petsc4py against the mpich wheel's MPI, the one the lammps wheel
# loads (docs/guides/mpi-and-clusters.md), into the folder $1, in a build venv of their own so that
# it can run beside the tests: `bash .ci/petsc.sh DIR` (about 35 + 8 minutes on 2 cores from a
# cold cache; pip's wheel cache keeps both, so a second run on one machine takes seconds). .ci/run
# starts it in the background and installs the wheels once the tests that must not see mpi4py
# have run. libpetsc's RUNPATH names the build venv's lib; deto preloads the wheel's libmpi first.
set -euo pipefail
WHEELS=$1
mkdir -p "$WHEELS"
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null && ! dpkg -s libopenblas-dev >/dev/null 2>&1; then
  apt-get update -q && apt-get install -y -q libopenblas-dev  # BLAS/LAPACK for PETSc's configure
fi
# one minor series for both: a petsc release out before its petsc4py would otherwise be built twice
PETSC_SERIES=${PETSC_SERIES:-3.26.*}
BUILD=$WHEELS/build-venv
python3 -m venv "$BUILD" && . "$BUILD/bin/activate"
pip install -q mpich mpi4py numpy
# the mpich wheel's compiler wrapper, not another MPI's on the PATH (.ci/versions.sh installs Open
# MPI); no Fortran: nothing of PETSc's needs it without MUMPS
export MPICC=$VIRTUAL_ENV/bin/mpicc PETSC_CONFIGURE_OPTIONS=--with-fc=0
start=$(date +%s)
pip wheel -q --no-deps --wheel-dir "$WHEELS" "petsc==$PETSC_SERIES"
pip install -q "$WHEELS"/petsc-*.whl
# a separate command: petsc4py builds against the PETSc just installed (in one command pip builds PETSc twice)
pip wheel -q --no-deps --wheel-dir "$WHEELS" "petsc4py==$PETSC_SERIES"
echo "ci: PETSc and petsc4py wheels in $(( $(date +%s) - start )) s: $(cd "$WHEELS" && ls ./*.whl | tr '\n' ' ')"
