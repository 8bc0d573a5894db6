"""ggpt.io."""
