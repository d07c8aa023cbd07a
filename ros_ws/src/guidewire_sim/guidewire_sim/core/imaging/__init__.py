"""Imaging: the C-arm geometry, the CT volume, the DRR renderer and the fluoroscopy image model
(noise, wire overlay)."""
