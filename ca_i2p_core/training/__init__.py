"""Training: the trainer (Adam, per-epoch lr decay, resume, DDP, AMP), CSV logs, validation metrics."""
