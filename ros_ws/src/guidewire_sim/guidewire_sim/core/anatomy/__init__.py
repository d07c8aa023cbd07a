"""Vessel trees: the guidewire-anatomy/1 file format, trees grown in the CT (heart, liver), procedural training shapes,
and the vessel motion models (cardiac, breathing) that move them."""
