"""Configuration: every invalid field raises a ValueError that names it; valid ones construct."""

import dataclasses

import pytest

from mjx_peg import EnvConfig, RenderConfig


@pytest.mark.parametrize(
    ("field", "kwargs"),
    [
        ("layout", {"layout": "nope"}),
        ("layout", {"layout": "PAPER"}),
        ("start_positions", {"start_positions": ()}),
        ("start_positions", {"start_positions": (0,)}),
        ("start_positions", {"start_positions": (1, 4)}),
        ("dx_mm", {"dx_mm": 0.0}),
        ("dx_mm", {"dx_mm": -6.0}),
        ("dy_mm", {"dy_mm": 0.0}),
        ("droll_deg", {"droll_deg": -10.0}),
        ("d_threshold_mm", {"d_threshold_mm": -1.0}),
        ("success_distance_mm", {"success_distance_mm": 0.0}),
        ("success_angle_deg", {"success_angle_deg": 0.0}),
        ("success_angle_deg", {"success_angle_deg": 90.5}),
        ("success_angle_deg", {"success_angle_deg": -5.0}),
        ("max_steps", {"max_steps": 0}),
        ("max_steps", {"max_steps": -100}),
        ("substeps", {"substeps": 0}),
        ("instrument", {"instrument": "teleport"}),
        ("instrument", {"instrument": "kinematic", "contacts": True}),
        ("render", {"render": {"image_size": 64}}),
        ("render.kernel", {"contacts": True, "render": RenderConfig(kernel="pallas")}),
    ],
)
def test_invalid_env_config_names_field(field, kwargs):
    with pytest.raises(ValueError) as info:
        EnvConfig(**kwargs)
    assert str(info.value).startswith(f"{field}:"), str(info.value)


@pytest.mark.parametrize(
    ("field", "kwargs"),
    [
        ("frame_width", {"frame_width": 0}),
        ("frame_height", {"frame_height": -1}),
        ("roi", {"roi": (0, 0, 10)}),
        ("roi", {"roi": (0, 0, 0, 10)}),
        ("roi", {"roi": (0, 0, 10, -1)}),
        ("roi", {"roi": (-1, 0, 10, 10)}),
        ("roi", {"roi": (0, -1, 10, 10)}),
        ("roi", {"roi": (100, 24, 100, 76)}),  # 200 > 192 wide
        ("roi", {"roi": (40, 100, 118, 76)}),  # 176 > 144 high
        ("roi", {"roi": (0, 0, 193, 144)}),
        ("roi", {"frame_width": 100, "roi": (40, 24, 118, 76)}),  # the default ROI, a smaller frame
        ("image_size", {"image_size": 0}),
        ("image_size", {"image_size": -64}),
        ("supersample", {"supersample": 0}),
        ("frame_stack", {"frame_stack": 0}),
        ("kernel", {"kernel": "triton"}),
        ("kernel", {"kernel": "XLA"}),
    ],
)
def test_invalid_render_config_names_field(field, kwargs):
    with pytest.raises(ValueError) as info:
        RenderConfig(**kwargs)
    assert str(info.value).startswith(f"{field}:"), str(info.value)


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"layout": "fls"},
        {"start_positions": (2,)},
        {"start_positions": (3, 1)},
        {"dx_mm": 0.5, "dy_mm": 20.0, "droll_deg": 90.0},
        {"d_threshold_mm": 0.0},
        {"success_angle_deg": 90.0, "success_distance_mm": 0.1},
        {"max_steps": 1, "substeps": 1},
        {"instrument": "kinematic"},
        {"scene_file": "/nowhere/scene.xml"},  # checked when the env loads it, not here
        {"render": RenderConfig(image_size=32, frame_stack=1, supersample=1)},
        {"instrument": "kinematic", "render": RenderConfig(kernel="pallas")},
    ],
)
def test_valid_env_configs_construct(kwargs):
    config = EnvConfig(**kwargs)
    for name, value in kwargs.items():
        assert getattr(config, name) == value


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"roi": (0, 0, 192, 144)},  # the whole frame fits exactly
        {"roi": (191, 143, 1, 1)},
        {"frame_width": 640, "frame_height": 480, "roi": (100, 100, 400, 300), "image_size": 84},
        {"supersample": 1, "frame_stack": 1},
        {"kernel": "pallas"},
    ],
)
def test_valid_render_configs_construct(kwargs):
    config = RenderConfig(**kwargs)
    for name, value in kwargs.items():
        assert getattr(config, name) == value


def test_defaults_match_design():
    config = EnvConfig()
    assert config.layout == "paper" and config.start_positions == (1, 2, 3)
    assert (config.dx_mm, config.dy_mm, config.droll_deg) == (6.0, 8.0, 10.0)
    assert config.d_threshold_mm == 10.0
    assert (config.success_distance_mm, config.success_angle_deg) == (10.0, 5.0)
    assert config.max_steps == 100
    assert (config.render.image_size, config.render.frame_stack) == (64, 4)


def test_configs_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        EnvConfig().max_steps = 3  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        RenderConfig().image_size = 3  # type: ignore[misc]
    # `replace` re-validates.
    with pytest.raises(ValueError, match=r"^max_steps:"):
        dataclasses.replace(EnvConfig(), max_steps=0)
