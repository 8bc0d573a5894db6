"""ggpt.sfm."""
