"""Benchmarks behind ``labyrinth bench``: each measures and prints JSON."""
