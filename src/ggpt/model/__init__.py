"""GGPT network: a PTv3 point-transformer backbone, the GGPT embedding and head, losses, checkpoints."""
