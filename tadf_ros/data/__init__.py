"""Sequences on disk: the EndoNeRF reader, the phantom generator, ground truth, exports."""
