"""Perception: pad detectors (ArUco, pattern) and, later, obstacle detectors."""
