"""Skylane simulator: truth vehicles and experiment harness. May import ``companion``; never the reverse."""
