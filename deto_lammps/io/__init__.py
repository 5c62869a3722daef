"""Files: atomic writes, dumps, history, checkpoints, the run folder and its lock."""
