"""The process around a run: stop requests from signals, progress of long minimisations."""
