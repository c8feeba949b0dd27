"""One module per command: each reads the run folder, calls pure functions, writes."""
