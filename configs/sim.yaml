# The simulator's Tello-like quadrotor (the demo's camera comes from its scenario).
platform:
  name: sim-tello
  kind: uav
camera:
  width: 480
  height: 360
  hfov_deg: 82.6
odometry:
  source: auto
control:
  lateral_mode: auto      # strafe: fly the offset from the taught path out sideways; off: heading only
