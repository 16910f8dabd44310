"""The ground observer node (`companion observe`): drones detected from the ground, tracked,
ranged from their known width and reported as ADSB_VEHICLE (the Ghost-YOLOv11n paper's system)."""
