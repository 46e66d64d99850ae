"""Retargeting motion onto armatures: bone mapping, rig kinds, the transfer with its floor frame,
synthetic walks and rigs for tests and benchmarks."""
