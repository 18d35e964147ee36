"""Reports built from recorded bags: what a run through the nodes published, scored with the
evaluation's metrics."""
