"""Skylane simulator: truth vehicles and experiment harness.

May import ``companion``; ``companion`` never imports this package.
"""
