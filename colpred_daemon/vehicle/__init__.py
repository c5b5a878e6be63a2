"""Autopilot links (MAVSDK offboard; null link for dry runs). NED/FRD conversion lives here."""
from .base import (ZERO, LinkError, NullLink, VehicleLink, VehicleStatus, VelocitySetpoint,
                   setpoint_from_flu)

__all__ = ["LinkError", "NullLink", "VehicleLink", "VehicleStatus", "VelocitySetpoint", "ZERO",
           "setpoint_from_flu"]
