"""ggpt.eval."""
