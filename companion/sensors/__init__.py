"""Sensors the companion reads directly: cameras (frame sources)."""
