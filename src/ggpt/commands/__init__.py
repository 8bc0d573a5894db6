"""Commands that chain several rooms (demo, reconstruct)."""
