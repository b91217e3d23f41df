# A winding outdoor route (~65 m): gentle and sharp turns both ways and a climb, light gusty wind.
name: curved
description: outdoor route with five turns and a 1 m climb, day, light gusts
scene:
  kind: outdoor
  seed: 2
camera:
  width: 480
  height: 360
  hfov_deg: 82.6
vehicle:
  preset: tello
start:
  altitude_m: 1.5
route:
  - {type: straight, speed_m_s: 0.8, distance_m: 8.0}
  - {type: turn, speed_m_s: 0.6, yaw_rate_deg_s: 15.0, angle_deg: 45.0}
  - {type: straight, speed_m_s: 0.8, distance_m: 6.0}
  - {type: turn, speed_m_s: 0.5, yaw_rate_deg_s: -20.0, angle_deg: 90.0}
  - {type: straight, speed_m_s: 0.8, distance_m: 6.0}
  - {type: climb, speed_m_s: 0.5, climb_m_s: 0.25, height_m: 1.0}
  - {type: turn, speed_m_s: 0.5, yaw_rate_deg_s: 25.0, angle_deg: 120.0}
  - {type: straight, speed_m_s: 0.8, distance_m: 8.0}
  - {type: turn, speed_m_s: 0.6, yaw_rate_deg_s: -15.0, angle_deg: 45.0}
  - {type: straight, speed_m_s: 0.8, distance_m: 10.0}
  - {type: turn, speed_m_s: 0.5, yaw_rate_deg_s: 20.0, angle_deg: 60.0}
  - {type: straight, speed_m_s: 0.8, distance_m: 8.0}
repeat:
  along_fraction: 0.5
  lateral_m: 0.3
lighting:
  condition: day
wind:              # gusts the autopilot mostly rejects: the teach flight wanders a little
  gust_std_m_s: 0.6
  gust_time_constant_s: 2.0
  rejection: 0.95
  seed: 2
