"""Learning: datasets from trials, training and fine-tuning, the model registry and its lineage."""
