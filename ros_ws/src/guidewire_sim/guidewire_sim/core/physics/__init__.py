"""Guidewire physics: the quasi-static discrete elastic rod, its numba kernels and Newton solver, lumen contact, the
wire presets, and the simulator that steps them in moving anatomy."""
