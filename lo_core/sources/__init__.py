"""Sequence sources other than the simulator: files on disk."""
