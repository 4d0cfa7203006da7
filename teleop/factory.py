"""The device a command line names: `make_device` for `mjx-peg teleop` and `mjx-peg study run`.

It reads the options of `teleop.cli` (`--device`, `--headless`, `--key-speed`, `--scale`,
`--replay-log`, and the hardware options of `teleop.cli.add_hardware_arguments`). A hardware
module is imported only when its device is named. Bad options raise `mjx_peg.usage.UsageError`
with a one-line message naming them (exit status 2).
"""

from __future__ import annotations

import pathlib

from mjx_peg.usage import UsageError


def marker_config(args):
    """The tracked marker: the controller file's, else the device's default (`--marker` for the handheld)."""
    from teleop.devices.marker import MarkerConfig

    if args.controller is not None:
        if args.marker is not None:
            raise UsageError("--marker: the controller file names the marker; drop one of them")
        try:
            marker = MarkerConfig.from_json(args.controller)
        except ValueError as error:
            raise UsageError(str(error)) from None
    else:
        color = args.marker == "color" or (args.device == "handheld" and args.marker is None)
        marker = MarkerConfig(kind="color" if color else "aruco")
    if args.device == "webcam" and marker.kind != "aruco":
        raise UsageError("--device webcam tracks an ArUco marker; a colour marker needs --device handheld")
    return marker


def make_device(args, model, mapping, clock):
    """The named device: scripted (`teleop.operators.ScriptedOperator`), replay, keyboard, handheld or webcam.

    Args:
        args: the parsed command line.
        model: the scene's MuJoCo model (the scripted operator reads its geometry).
        mapping: the session's `teleop.config.MappingConfig` (the scripted operator inverts it).
        clock: the clock that stamps the samples of the scripted, replay and keyboard devices.
    """
    from teleop.devices.base import DeviceError

    if args.device == "scripted":
        from mjx_peg.geometry import SceneGeometry
        from teleop.operators.scripted import ScriptedOperator

        return ScriptedOperator(SceneGeometry.from_model(model), mapping, clock=clock)
    if args.device == "replay":
        from teleop.devices.replay import ReplayDevice

        replay_log = getattr(args, "replay_log", None)
        if replay_log is None:
            raise UsageError("--device replay needs --replay-log LOG")
        return ReplayDevice(replay_log, clock=clock)
    if args.device == "keyboard":
        from teleop.devices.keyboard import KeyboardMouseDevice

        if args.headless:
            raise UsageError("--device keyboard needs the window (drop --headless)")
        return KeyboardMouseDevice(speed_mm_s=args.key_speed / args.scale, clock=clock)
    marker = marker_config(args)
    try:
        if args.device == "handheld":
            from teleop.devices.handheld import HandheldController

            if args.camera is not None and not pathlib.Path(args.camera).is_dir():
                raise UsageError(f"--camera {args.camera}: the handheld plays a recorded RGB-D folder, not found")
            return HandheldController.open(
                marker, recording=args.camera, imu_port=args.imu_port, pedal_path=args.pedal, loop=args.loop
            )
        from teleop.devices.webcam import WebcamController

        camera = "0" if args.camera is None else args.camera
        camera = int(camera) if camera.isdigit() else camera
        return WebcamController.open_camera(
            camera=camera,
            intrinsics=args.intrinsics,
            marker=marker,
            imu_port=args.imu_port,
            pedal_path=args.pedal,
            loop=args.loop,
        )
    except ImportError as error:
        raise UsageError(f"--device {args.device}: needs a missing package ({error.name})") from None
    except DeviceError as error:
        raise UsageError(str(error)) from None
