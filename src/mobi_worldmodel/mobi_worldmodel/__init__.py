"""Relational world model: frames, uncertain transforms, Kalman merging, hierarchy, map store."""
