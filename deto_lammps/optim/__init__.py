"""The optimisation: objective and sensitivity, filter, optimality criteria, the loop and the run around it."""
