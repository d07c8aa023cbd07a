"""Sensors read off the simulated wire: FBG strain of a multi-core fibre."""
