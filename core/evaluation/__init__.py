"""Measuring the model: the held-out evaluation, metrics, synthetic sensor frames and every benchmark's measuring
(fit, track, extract, template, sensor, fine-tuning); the CLI's ``bench`` only prints and writes what they return."""
