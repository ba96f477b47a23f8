"""Figures and reports: what the car sees, how the models compare."""
