/* The part of <mpi.h> that LAMMPS' public headers use, with MPICH's ABI (handles are int).
 *
 * deto_lammps compiles bond_style deto against an installed LAMMPS's headers, and those
 * include <mpi.h>. The lammps wheels of 2023 and 2024 bundle MPICH's library but not its
 * headers. The plugin calls no MPI function itself: it needs the types' sizes, so that the
 * LAMMPS classes it derives from have the layout the library was built with. This header is
 * used only when no real mpi.h is found and the library reports 4-byte communicators (MPICH,
 * Intel MPI and LAMMPS' serial STUBS all use int handles; Open MPI's are pointers and need
 * its own headers). Values from MPICH 4's mpi.h.
 */
#ifndef DETO_MPICH_ABI_MPI_H
#define DETO_MPICH_ABI_MPI_H

typedef int MPI_Comm;
typedef int MPI_Datatype;
typedef int MPI_Group;
typedef int MPI_Op;
typedef int MPI_Request;
typedef int MPI_Info;
typedef int MPI_Win;
typedef int MPI_Errhandler;
typedef long MPI_Aint;
typedef long long MPI_Offset;
typedef int MPI_Fint;

#define MPI_COMM_WORLD ((MPI_Comm)0x44000000)
#define MPI_INT ((MPI_Datatype)0x4c000405)
#define MPI_LONG ((MPI_Datatype)0x4c000807)
#define MPI_LONG_LONG_INT ((MPI_Datatype)0x4c000809)
#define MPI_LONG_LONG MPI_LONG_LONG_INT
#define MPI_DOUBLE ((MPI_Datatype)0x4c00080b)

#endif
