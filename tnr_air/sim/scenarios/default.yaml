# A basic outdoor route of about 50 m with two turns, by day, for a Tello-like quadrotor.
name: default
description: outdoor route, ~50 m, one right and one left turn, day, no wind
scene:
  kind: outdoor
  seed: 1
camera:            # Tello's field of view at half its 960x720 resolution
  width: 480
  height: 360
  hfov_deg: 82.6
vehicle:
  preset: tello
start:
  x_m: 0.0
  y_m: 0.0
  altitude_m: 1.5
  yaw_deg: 0.0
route:
  - {type: hover, duration_s: 1.0}
  - {type: straight, speed_m_s: 1.0, distance_m: 15.0}
  - {type: turn, speed_m_s: 0.5, yaw_rate_deg_s: 20.0, angle_deg: 90.0}
  - {type: straight, speed_m_s: 1.0, distance_m: 15.0}
  - {type: turn, speed_m_s: 0.5, yaw_rate_deg_s: -20.0, angle_deg: 60.0}
  - {type: straight, speed_m_s: 1.0, distance_m: 15.0}
  - {type: hover, duration_s: 1.0}
repeat:
  along_fraction: 0.5
  lateral_m: 0.3
lighting:
  condition: day
control_period_s: 0.05
