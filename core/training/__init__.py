"""Training the model on Anny bodies: identities, SDF samples, the dataset, the losses (paper
section 3.3) and the trainer."""
