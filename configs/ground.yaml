# A ground robot (ArduPilot Rover over MAVLink) with wheel odometry: skid-steer or a car (docs/vehicles.md).
platform:
  name: rover
  kind: ground
  steering: auto          # auto: from the Rover's servo functions (73/74 ThrottleLeft/Right: skid; else a car); skid | ackermann
  min_turn_radius_m: null # a car's tightest turn (m); null: the Rover's TURN_RADIUS
camera:
  width: 640
  height: 480
  hfov_deg: 70.0
odometry:
  source: telemetry
control:
  lateral_mode: steer     # a ground robot cannot strafe: it turns towards the path (Stanley; a car within its radius)
safety:
  max_forward_m_s: 1.0
  max_lateral_m_s: 0.0
  max_vertical_m_s: 0.0
  max_yaw_rate_deg_s: 60.0
  min_altitude_m: null
  max_altitude_m: null
  end_action: hover       # ground robots stop; return: drive the route back to its start (backwards)
  return_end_action: hover
mavlink:
  connect: udpin:0.0.0.0:14550
  camera: "0"             # "" for none (vehicle check only: teach and repeat need a camera)
  boot_timeout_s: 120.0   # started with the vehicle: wait this long for its position estimate before driving
  hand_back_mode: HOLD    # a Rover has no LAND: a hand-back (the dead-man, low battery) stops it in HOLD
