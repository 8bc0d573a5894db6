"""Training GGPT: pre-processed windows with real-SfM guidance (``data``), the loop with resume and
dev evaluation (``loop``), data parallelism under torchrun (``ddp``), the command (``cli``)."""
