"""ggpt.refine."""
