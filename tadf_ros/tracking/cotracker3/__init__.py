"""CoTracker3 (online) in plain torch, loading the official checkpoints unchanged."""

from tadf_ros.tracking.cotracker3.protocol import fixture_state_dict, load_model, run_protocol

__all__ = ['fixture_state_dict', 'load_model', 'run_protocol']
