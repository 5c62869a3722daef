"""The mechanics of a bond network: lattices, bond laws, network kernels, stress, reactions."""
