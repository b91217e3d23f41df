# A long outdoor route (~150 m) through a varied scene: long straights, gentle and sharp turns both ways.
name: long
description: outdoor route, ~150 m, six turns, day
scene:
  kind: outdoor
  seed: 7
camera:
  width: 480
  height: 360
  hfov_deg: 82.6
vehicle:
  preset: tello
start:
  altitude_m: 1.5
route:
  - {type: hover, duration_s: 1.0}
  - {type: straight, speed_m_s: 1.0, distance_m: 30.0}
  - {type: turn, speed_m_s: 0.8, yaw_rate_deg_s: 15.0, angle_deg: 60.0}
  - {type: straight, speed_m_s: 1.0, distance_m: 25.0}
  - {type: turn, speed_m_s: 0.5, yaw_rate_deg_s: -25.0, angle_deg: 100.0}
  - {type: straight, speed_m_s: 1.0, distance_m: 20.0}
  - {type: turn, speed_m_s: 0.8, yaw_rate_deg_s: 10.0, angle_deg: 40.0}
  - {type: straight, speed_m_s: 1.0, distance_m: 25.0}
  - {type: turn, speed_m_s: 0.5, yaw_rate_deg_s: 20.0, angle_deg: 70.0}
  - {type: straight, speed_m_s: 1.0, distance_m: 15.0}
  - {type: turn, speed_m_s: 0.6, yaw_rate_deg_s: -15.0, angle_deg: 45.0}
  - {type: straight, speed_m_s: 1.0, distance_m: 15.0}
  - {type: hover, duration_s: 1.0}
repeat:
  along_fraction: 0.5
  lateral_m: 0.3
lighting:
  condition: day
