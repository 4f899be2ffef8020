"""Environments and their physical building blocks (humans, paths, surfaces, sensors)."""
