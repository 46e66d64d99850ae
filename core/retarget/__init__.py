"""Retargeting motion onto armatures: bone mapping, rig kinds, the two skeletons as arrays, world-space alignment,
the transfer with its floor frame (feet and skin), quality on bones, synthetic walks and rigs for tests and
benchmarks."""
