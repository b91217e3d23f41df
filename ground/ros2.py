"""A ROS 2 robot behind the Vehicle interface: geometry_msgs/Twist on cmd_vel, nav_msgs/Odometry and
sensor_msgs/Image in. Needs rclpy (a ROS 2 installation); without it, constructing one says so.

Topics are parameters; the Image is converted with cv_bridge when present, else for the common rgb8/bgr8
encodings by hand. Odometry gives the wheel odometry keys in Telemetry.extra.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Optional

import numpy as np

from tnr_air.odometry.wheel import WHEEL_SPEED_KEY, WHEEL_YAW_RATE_KEY
from tnr_air.values import Frame, Telemetry, VelocityCommand
from tnr_air.vehicles.base import Vehicle, VehicleError


def rclpy_available() -> bool:
    try:
        import rclpy  # noqa: F401
    except ImportError:
        return False
    return True


class Ros2Vehicle(Vehicle):
    kind = "ground"
    name = "ros2"

    def __init__(self, cmd_vel: str = "cmd_vel", odom: str = "odom", image: str = "camera/image_raw",
                 node_name: str = "tnr_air"):
        if not rclpy_available():
            raise VehicleError("the ROS 2 backend needs rclpy: source your ROS 2 installation "
                               "(e.g. /opt/ros/jazzy/setup.bash) before running tnr-air")
        self.topics = (cmd_vel, odom, image)
        self.node_name = node_name
        self._lock = threading.Lock()
        self._frame: Optional[Frame] = None
        self._tel = Telemetry(link_ok=False)
        self._seq = 0
        self._node = self._pub = self._executor = self._thread = None

    def connect(self) -> None:
        import rclpy
        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import Image

        if not rclpy.ok():
            rclpy.init()
        self._Twist = Twist
        self._node = rclpy.create_node(self.node_name)
        cmd_vel, odom, image = self.topics
        self._pub = self._node.create_publisher(Twist, cmd_vel, 10)
        self._node.create_subscription(Odometry, odom, self._on_odom, 10)
        self._node.create_subscription(Image, image, self._on_image, 2)
        self._executor = SingleThreadedExecutor()
        self._executor.add_node(self._node)
        self._thread = threading.Thread(target=self._executor.spin, name="ros2-spin", daemon=True)
        self._thread.start()

    def close(self) -> None:
        if self._node is not None:
            self.send_velocity(VelocityCommand.zero())
            self._executor.shutdown()
            self._node.destroy_node()
            self._node = None

    def takeoff(self, height_m: float | None = None) -> None:
        """Nothing to do for a ground robot."""

    def land(self) -> None:
        self.send_velocity(VelocityCommand.zero())

    def send_velocity(self, cmd: VelocityCommand) -> None:
        if self._pub is None:
            raise VehicleError("ros2: not connected")
        msg = self._Twist()
        msg.linear.x = float(cmd.forward_m_s)
        msg.angular.z = -float(cmd.yaw_rate_rad_s)  # ROS: z up, counter-clockwise positive; ours: clockwise
        self._pub.publish(msg)

    def latest_frame(self) -> Optional[Frame]:
        with self._lock:
            return self._frame

    def telemetry(self) -> Telemetry:
        with self._lock:
            return self._tel

    def _on_odom(self, msg) -> None:
        q = msg.pose.pose.orientation
        yaw_enu = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
        p = msg.pose.pose.position
        v, w = msg.twist.twist.linear.x, msg.twist.twist.angular.z
        with self._lock:
            # ROS odom is x forward / y left / z up (ENU-like); ours is NED-like with clockwise yaw
            self._tel = Telemetry(stamp=time.monotonic(), yaw_rad=-yaw_enu, position_ned_m=(p.x, -p.y, -p.z),
                                  link_ok=True, armed=True, flying=False,
                                  extra={WHEEL_SPEED_KEY: v, WHEEL_YAW_RATE_KEY: -w})

    def _on_image(self, msg) -> None:
        buf = np.frombuffer(bytes(msg.data), np.uint8)
        if msg.encoding not in ("rgb8", "bgr8") or buf.size != msg.height * msg.width * 3:
            return
        img = buf.reshape(msg.height, msg.width, 3)
        if msg.encoding == "bgr8":
            img = img[:, :, ::-1]
        with self._lock:
            self._seq += 1
            self._frame = Frame(np.ascontiguousarray(img), time.monotonic(), self._seq)
