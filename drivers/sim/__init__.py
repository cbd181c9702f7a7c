"""Simulated twins of every device, driven by one seeded :class:`World`.

Each twin sits behind the exact interface its real driver uses (an smbus2-like
bus, a pseudo-terminal, an edge source), so the real driver code runs on it.
"""
