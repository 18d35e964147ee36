"""The TADF model (EndoSurf-style fields + NeuS rendering + losses) and its trainer."""
