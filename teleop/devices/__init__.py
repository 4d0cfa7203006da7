"""Input devices of the interactive runtime, all behind `teleop.devices.base.Device`."""

from teleop.devices.base import ControllerSample, Device, DeviceError

__all__ = ["ControllerSample", "Device", "DeviceError"]
