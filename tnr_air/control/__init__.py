"""Control for repeat: image shift -> yaw/vertical rate, forward speed from the taught profile, and the safety
layer between the controller and the vehicle."""

from tnr_air.control.controller import ControlOutput, Controller, down_correction_m_s, yaw_correction_rad_s
from tnr_air.control.geofence import RouteCorridor
from tnr_air.control.profile import TaughtProfile
from tnr_air.control.safety import SafetyAction, SafetyDecision, SafetyInputs, SafetyLayer

__all__ = ["ControlOutput", "Controller", "RouteCorridor", "SafetyAction", "SafetyDecision", "SafetyInputs",
           "SafetyLayer", "TaughtProfile", "down_correction_m_s", "yaw_correction_rad_s"]
