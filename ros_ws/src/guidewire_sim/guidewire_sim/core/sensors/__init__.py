"""Sensors read off the simulated wire: the multi-core fibre strain model (``fbg``) and the shape sensors one can buy
(``models``: an FBG array, distributed OFDR sensing)."""
