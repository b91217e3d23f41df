"""Vehicle backends behind one interface (tnr_air.vehicles.base.Vehicle): sim, tello, mavlink, mavsdk."""

from __future__ import annotations

from typing import Optional

from tnr_air.values import Frame, Telemetry, VelocityCommand
from tnr_air.vehicles.base import Vehicle, VehicleError

__all__ = ["BACKENDS", "Frame", "Telemetry", "Vehicle", "VehicleError", "VelocityCommand", "create_vehicle"]

BACKENDS = ("sim", "tello", "mavlink", "mavsdk")


def create_vehicle(kind: str, cfg, connect: Optional[str] = None, camera: Optional[str] = None,
                   scenario=None, start="teach") -> Vehicle:
    """The backend `kind` configured from `cfg` (a Config). `connect` overrides the address (Tello HOST[:PORT],
    a MAVLink connection string, a MAVSDK URL), `camera` the MAVLink/MAVSDK camera source; `scenario`/`start`
    choose the simulator's world and start pose. Backends are imported only when asked for."""
    from tnr_air.config import replace

    if kind == "tello":
        from tnr_air.vehicles.tello import TelloVehicle

        tello = cfg.tello
        if connect:
            host, _, port = connect.partition(":")
            if port and not port.isdigit():
                raise VehicleError(f"--connect {connect!r}: expected HOST or HOST:PORT for a Tello")
            tello = replace(tello, host=host, **({"command_port": int(port)} if port else {}))
        return TelloVehicle(tello)
    if kind == "mavlink":
        from tnr_air.vehicles.mavlink import MavlinkVehicle

        mav = cfg.mavlink
        if connect:
            mav = replace(mav, connect=connect)
        if camera is not None:
            mav = replace(mav, camera=camera)
        return MavlinkVehicle(mav)
    if kind == "mavsdk":  # PX4 through MAVSDK; shares the mavlink: section (its connect string translated)
        from tnr_air.vehicles.mavsdk_backend import MavsdkVehicle

        mav = cfg.mavlink
        if connect:
            mav = replace(mav, connect=connect)
        if camera is not None:
            mav = replace(mav, camera=camera)
        return MavsdkVehicle(mav)
    if kind == "sim":
        from tnr_air.vehicles.sim import SimVehicle

        return SimVehicle(scenario or "default", start=start)
    raise VehicleError(f"unknown vehicle {kind!r}; choose one of {', '.join(BACKENDS)}")
