"""Harnesses around the simulator: the scripted oracle controller, physics verification against analytic results,
benchmarks and run pictures."""
