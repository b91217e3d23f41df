"""Stand-in vehicles that speak the real protocols on 127.0.0.1: a Tello (UDP SDK) and a MAVLink autopilot
(ArduPilot or PX4 flavour). Tests and `tnr-air vehicle check` fly the real client stacks against them."""
