"""ggpt.synth."""
