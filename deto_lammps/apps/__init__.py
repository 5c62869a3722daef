"""What users run on top of the loop: load-displacement curves, export to LAMMPS, sweeps, pictures."""
