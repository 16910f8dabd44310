"""The ground observer node (`companion observe`): drones detected from the ground, tracked,
ranged from their known width and reported as ADSB_VEHICLE (seed 002's system)."""
