"""Hierarchical route search, paths and missions."""
