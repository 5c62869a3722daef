"""Equilibrium by LAMMPS energy minimisation: the engine, its inputs, the runtime and the bond_style deto plugin."""
