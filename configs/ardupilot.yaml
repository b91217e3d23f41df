# An ArduCopter vehicle in GUIDED mode; camera from an RTSP stream.
platform:
  name: ardupilot
  kind: uav
camera:
  width: 1280
  height: 720
  hfov_deg: 90.0
odometry:
  source: telemetry
control:
  lateral_mode: auto      # auto (strafe on a uav) | strafe | steer (turn towards the path; a fixed wing) | off
safety:
  max_forward_m_s: 2.0
  max_vertical_m_s: 1.0
  max_yaw_rate_deg_s: 45.0
  min_altitude_m: 1.5
  max_altitude_m: 30.0
  end_action: hover       # hover | land | return (fly the route back to its start)
  return_end_action: land # back at the start after a return: hover | land
  low_battery_action: hand_back   # stop commanding; ArduPilot's battery failsafe (RTL/land) acts
mavlink:
  connect: tcp:127.0.0.1:5760
  camera: rtsp://192.168.1.10:8554/video
  takeoff_height_m: 3.0
  boot_timeout_s: 120.0   # started with the vehicle: wait this long for its position estimate before flying
  # start_channel: 7     # --start-on-switch: channel 7 up starts tnr-air (or the pilot selects GUIDED)
  hand_back_mode: LAND   # what the dead-man and a low battery switch to
