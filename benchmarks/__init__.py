"""Benchmarks and reproduction scripts for sb3-vbppe (not part of the installed package)."""
