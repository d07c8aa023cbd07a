"""Vessel trees: the guidewire-anatomy/1 file format, trees grown in the CT (heart, liver), procedural training shapes,
and the vessel motion models (cardiac, breathing) that move them."""

#: the named trees (``ct_trees.build_anatomy``), here so that a CLI can list them without importing the growth code
ANATOMY_NAMES = ('ybif', 'heart', 'liver')
