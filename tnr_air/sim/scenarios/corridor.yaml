# An indoor corridor (2 m wide, 2.7 m high) with two right-angle corners, ceiling lights on.
name: corridor
description: indoor corridor, ~40 m, two 90 degree corners turned on the spot, lights on
scene:
  kind: corridor
  seed: 3
  corridor_width_m: 2.0
  corridor_height_m: 2.7
camera:
  width: 480
  height: 360
  hfov_deg: 82.6
vehicle:
  preset: tello
start:
  altitude_m: 1.2
route:
  - {type: hover, duration_s: 1.0}
  - {type: straight, speed_m_s: 0.6, distance_m: 18.0}
  - {type: turn, yaw_rate_deg_s: 30.0, angle_deg: 90.0}
  - {type: straight, speed_m_s: 0.6, distance_m: 12.0}
  - {type: turn, yaw_rate_deg_s: -30.0, angle_deg: 90.0}
  - {type: straight, speed_m_s: 0.6, distance_m: 10.0}
  - {type: hover, duration_s: 1.0}
repeat:
  along_fraction: 0.5
  lateral_m: 0.3
lighting:
  condition: day
