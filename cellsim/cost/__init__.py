"""Compute costs from the kernels themselves: instruction counts (Oclgrind), cost profiles and issue models."""
