"""Simulated rearrangement environments, the offline dataset, oracle entities and the sim bridge
node."""
