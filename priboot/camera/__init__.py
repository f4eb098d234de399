"""A camera SUMO does not have: a front semantic camera with per-pixel depth, and a LiDAR-like
range scan, drawn from the map and the Frame's actors (non-privileged observations for students).
"""
