"""Run scripts, parameters, bag and topic tools, and the gwnav command."""
