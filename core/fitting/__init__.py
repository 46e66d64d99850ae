"""Fitting a body to scans and tracking clouds (paper section 4.5): scan preparation, the pose
search, the optimised body and its losses, fit and track, and the quality of a fit."""
