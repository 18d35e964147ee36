"""Offline evaluation: the paper's metrics, track accuracy, LPIPS and figures."""
