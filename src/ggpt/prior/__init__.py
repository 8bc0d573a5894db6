"""ggpt.prior."""
