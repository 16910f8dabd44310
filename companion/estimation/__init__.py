"""Estimation: vehicle state history and the landing-target estimate in the local NED frame."""
