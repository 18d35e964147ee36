"""Pinhole geometry, the direct estimate, stereo depth, meshes and the colour map (numpy)."""
