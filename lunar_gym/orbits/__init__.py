"""Periodic orbits: differential correction, continuation and the family catalogue."""
