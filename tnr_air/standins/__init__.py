"""Stand-in vehicles that speak the real protocols on 127.0.0.1: a Tello (UDP SDK) and a MAVLink autopilot
(ArduPilot Copter or Rover, or PX4). They are simulators, beside tnr_air/sim, whose flight model they fly; the
backends in tnr_air/vehicles know nothing of them. Tests and `tnr-air vehicle check` fly the real client stacks
(djitellopy, pymavlink, MAVSDK) against them; `tnr-air vehicle peer` runs one."""
