"""Ablations: matched-seed comparisons of two settings, printed as a table."""
