"""Console scripts: one module per command, with the shared one-line error handling."""
