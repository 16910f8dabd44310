"""The vehicle link: the only code that knows MAVSDK (and, for LANDING_TARGET, pymavlink)."""
