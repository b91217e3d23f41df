# A differential-drive ground robot (ArduPilot Rover over MAVLink) with wheel odometry.
platform:
  name: rover
  kind: ground
camera:
  width: 640
  height: 480
  hfov_deg: 70.0
odometry:
  source: telemetry
safety:
  max_forward_m_s: 1.0
  max_lateral_m_s: 0.0
  max_vertical_m_s: 0.0
  max_yaw_rate_deg_s: 60.0
  min_altitude_m: null
  max_altitude_m: null
  end_action: hover       # ground robots stop
mavlink:
  connect: udpin:0.0.0.0:14550
  camera: "0"
  hand_back_mode: HOLD    # a Rover has no LAND: a hand-back (the dead-man, low battery) stops it in HOLD
