"""Training: dataset loading, the training loop, checkpoints, distributed set-up."""
