"""Input devices of the interactive runtime, all behind `teleop.devices.base.Device`.

Importing this package needs no hardware library: pyrealsense2, evdev, pyserial and ahrs are
imported when a device that needs them connects.
"""

from teleop.devices.base import ControllerSample, Device, DeviceError
from teleop.devices.handheld import CallableFrameSource, Frame, HandheldController, RealSenseCamera, TrackedController
from teleop.devices.imu import ImuStream, OrientationEstimator, SerialImu
from teleop.devices.keyboard import CommandKeys, KeyboardMouseDevice, KeyCommands, Keymap
from teleop.devices.pedal import EvdevPedal
from teleop.devices.tracking import CameraIntrinsics
from teleop.devices.webcam import VideoCaptureCamera, WebcamController

__all__ = [
    "CallableFrameSource",
    "CameraIntrinsics",
    "CommandKeys",
    "ControllerSample",
    "Device",
    "DeviceError",
    "EvdevPedal",
    "Frame",
    "HandheldController",
    "ImuStream",
    "KeyCommands",
    "KeyboardMouseDevice",
    "Keymap",
    "OrientationEstimator",
    "RealSenseCamera",
    "SerialImu",
    "TrackedController",
    "VideoCaptureCamera",
    "WebcamController",
]
