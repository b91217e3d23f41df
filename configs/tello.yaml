# DJI Tello (djitellopy). Camera: 960x720, ~82.6 deg horizontal field of view.
platform:
  name: tello
  kind: uav
camera:
  width: 960
  height: 720
  hfov_deg: 82.6
features:
  extractor: xfeat
  max_keypoints: 1024
odometry:
  source: auto            # the Tello reports its velocity (vgx/vgy/vgz); dead reckoning otherwise
  time_constant_s: 0.4
control:
  lateral_mode: auto      # auto (strafe on a uav) | strafe | steer (turn towards the path; a fixed wing) | off
safety:
  max_forward_m_s: 1.0
  max_lateral_m_s: 0.5
  max_vertical_m_s: 0.5
  max_yaw_rate_deg_s: 45.0
  min_altitude_m: 0.5
  max_altitude_m: 5.0
  low_battery_pct: 20.0
  low_battery_action: land
  end_action: land        # hover | land | return (fly the route back to its start)
  return_end_action: land # back at the start after a return: hover | land
  link_lost_action: land  # return: a link that comes back after a loss turns the flight back
tello:
  host: 192.168.10.1
  low_battery_pct: 15.0
  takeoff_height_m: 1.2
