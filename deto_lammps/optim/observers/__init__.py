"""What a run attaches to its design iterations (``optim.run``): one observer a module, each told
of the run's moments in the order the run lists them (``observers.protocol``)."""
