"""Benchmarks of the ANTSMC-AUV co-simulation (run by hand: python -m benchmarks.run)."""
