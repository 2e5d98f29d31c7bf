"""The learned GPyTorch models: batched SVGPs, the per-object models, checkpoints, metrics."""
