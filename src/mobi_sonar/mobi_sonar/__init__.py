"""Sonar interpretation: scans to lines, corners, free space, specularities, patches."""
