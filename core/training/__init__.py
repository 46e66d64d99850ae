"""Training the model on Anny bodies: identities, SDF samples, synthetic scans (raw training data and the
benchmarks' inputs), the dataset, the losses (paper section 3.3), the trainer, imported scans and the held-out
judge of a fine-tune."""
