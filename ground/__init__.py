"""Ground-robot adapter for tnr-air (differential drive, wheel odometry)."""
