"""The scene: shipped assets are current, the loader names the file in every error, dimensions fit."""

import re

import mujoco
import numpy as np
import pytest

from mjx_peg import EnvConfig, SceneFileError, cli, load_scene, make_env, scene
from mjx_peg.dimensions import LAYOUTS, RingDimensions, scene_dimensions

_MM = 1e-3
LAYOUT_NAMES = sorted(LAYOUTS)


# ----------------------------------------------------------------------------------------
# Shipped assets
# ----------------------------------------------------------------------------------------
def test_scene_check_passes(capsys):
    assert cli.main(["scene", "--check"]) == 0
    assert "current" in capsys.readouterr().out


@pytest.mark.parametrize("layout", LAYOUT_NAMES)
def test_assets_equal_build_scene_xml(layout):
    path = scene.asset_path(layout)
    assert path.is_file()
    assert path.read_text() == scene.build_scene_xml(scene_dimensions(layout))


def test_scene_check_detects_stale_asset(monkeypatch, tmp_path, capsys):
    """`--check` must fail (status 2, naming the file) when an asset differs from the builder."""
    stale = tmp_path / "peg_transfer_paper.xml"
    stale.write_text(scene.asset_path("paper").read_text().replace('fovy="45"', 'fovy="46"'))
    (tmp_path / "peg_transfer_fls.xml").write_text(scene.asset_path("fls").read_text())
    monkeypatch.setattr(scene, "ASSETS_DIR", tmp_path)
    assert cli.main(["scene", "--check"]) == 2
    err = capsys.readouterr().err
    assert str(stale) in err
    assert "peg_transfer_fls.xml" not in err


def test_asset_path_rejects_unknown_layout():
    with pytest.raises(ValueError, match=r"^layout:"):
        scene.asset_path("nope")


# ----------------------------------------------------------------------------------------
# Loader
# ----------------------------------------------------------------------------------------
def test_load_missing_file_names_it(tmp_path):
    path = tmp_path / "missing" / "scene.xml"
    with pytest.raises(SceneFileError) as info:
        load_scene(path)
    assert str(path) in str(info.value)
    with pytest.raises(SceneFileError):  # a directory is not a scene file either
        load_scene(tmp_path)


@pytest.mark.parametrize(
    "text",
    [
        "this is not XML at all \x00\x01",
        "<mujoco><worldbody><geom type='sphere'></worldbody>",  # unclosed tag
        "<mujoco><worldbody><geom type='nosuchtype' size='1'/></worldbody></mujoco>",
        "",
    ],
    ids=["garbage", "unclosed", "bad-attribute", "empty"],
)
def test_load_malformed_file_names_it(tmp_path, text):
    path = tmp_path / "bad.xml"
    path.write_text(text)
    with pytest.raises(SceneFileError) as info:
        load_scene(path)
    assert str(path) in str(info.value)
    assert isinstance(info.value, ValueError)


def _without_ring(xml: str) -> str:
    """The shipped scene with the ring's body removed."""
    stripped, count = re.subn(r'\s*<body name="ring".*?</body>', "", xml, flags=re.DOTALL)
    assert count == 1
    return stripped


def test_load_valid_mjcf_without_ring_names_file_and_ring(tmp_path):
    path = tmp_path / "no_ring.xml"
    path.write_text(_without_ring(scene.asset_path("paper").read_text()))
    mujoco.MjModel.from_xml_path(str(path))  # valid MJCF for MuJoCo itself
    with pytest.raises(SceneFileError) as info:
        load_scene(path)
    message = str(info.value)
    assert str(path) in message
    assert "ring" in message
    assert "tip" not in message.split(str(path))[-1]  # only what is missing is named


def test_load_minimal_mjcf_names_missing_elements(tmp_path):
    path = tmp_path / "minimal.xml"
    path.write_text('<mujoco><worldbody><geom type="sphere" size="0.01"/></worldbody></mujoco>')
    with pytest.raises(SceneFileError) as info:
        load_scene(path)
    message = str(info.value)
    assert str(path) in message
    for name in (scene.CAMERA, scene.RING_BODY, scene.TIP_SITE, *scene.TOOL_JOINTS, *scene.JAW_JOINTS):
        assert name in message


def test_env_with_missing_scene_file_raises(tmp_path):
    path = tmp_path / "nowhere.xml"
    with pytest.raises(SceneFileError) as info:
        make_env(EnvConfig(scene_file=str(path)))
    assert str(path) in str(info.value)


@pytest.mark.parametrize("layout", LAYOUT_NAMES)
def test_both_layouts_load(layout):
    model = load_scene(scene.asset_path(layout))
    dims = scene_dimensions(layout)
    assert model.camera(scene.CAMERA).id >= 0
    assert model.body(scene.RING_BODY).id >= 0
    assert model.nu == len(scene.ACTUATORS)
    pegs = [model.geom(g).name for g in range(model.ngeom) if model.geom(g).name.startswith("peg_")]
    assert len(pegs) == len(dims.layout.pegs)
    for i, (x, y) in enumerate(dims.layout.pegs):
        np.testing.assert_allclose(model.geom(f"peg_{i}").pos[:2], np.array([x, y]) * _MM, atol=1e-7)
    walls = [g for g in range(model.ngeom) if model.geom_bodyid[g] == model.body(scene.RING_BODY).id]
    assert len(walls) == dims.ring.num_sides
    # The ring starts on position 1.
    np.testing.assert_allclose(
        model.body(scene.RING_BODY).pos[:2], np.array(dims.layout.pegs[dims.layout.positions[0]]) * _MM, atol=1e-7
    )


def test_layouts_differ():
    paper, fls = (load_scene(scene.asset_path(name)) for name in ("paper", "fls"))
    assert paper.ngeom != fls.ngeom
    assert len(scene_dimensions("fls").layout.pegs) == 12


# ----------------------------------------------------------------------------------------
# Dimensions
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("layout", LAYOUT_NAMES)
def test_ring_hole_inradius_exceeds_peg_radius(layout):
    dims = scene_dimensions(layout)
    assert dims.ring.hole_inradius > dims.board.peg_radius
    assert dims.ring.hole_inradius == pytest.approx(dims.ring.apothem - dims.ring.wall_thickness / 2)


def test_ring_side_length():
    ring = RingDimensions()
    assert ring.side_length == pytest.approx(2.0 * 7.0 * np.sqrt(3.0))  # 3 sides, apothem 7


@pytest.mark.parametrize("layout", LAYOUT_NAMES)
def test_ring_hole_fits_over_peg_in_compiled_model(layout):
    """From the MJCF itself: centred on a peg, every wall's inner face clears the peg."""
    model = load_scene(scene.asset_path(layout))
    ring = model.body(scene.RING_BODY).id
    peg_radius = model.geom("peg_0").size[0]
    peg_top = model.geom("peg_0").pos[2] + model.geom("peg_0").size[1]
    for g in range(model.ngeom):
        if model.geom_bodyid[g] != ring:
            continue
        inner_face = np.linalg.norm(model.geom_pos[g, :2]) - model.geom_size[g, 0]  # size[0]: half thickness
        assert inner_face > peg_radius
        # The walls are long enough to close the polygon around the hole.
        half_length = model.geom_size[g, 1]
        assert half_length >= np.linalg.norm(model.geom_pos[g, :2]) * np.tan(np.pi / 3) - 1e-9
        # Resting on the board, the ring's top is below the peg's: it sits on the peg.
        assert model.body(scene.RING_BODY).pos[2] + model.geom_size[g, 2] < peg_top


@pytest.mark.parametrize("layout", LAYOUT_NAMES)
def test_tip_height_clears_peg_tops(layout):
    """The coarse-control height: 40 mm above the table, 10 mm above the peg tops."""
    dims = scene_dimensions(layout)
    peg_top = dims.board.size[2] + dims.board.peg_height
    assert dims.layout.tip_height == pytest.approx(40.0)
    assert dims.layout.tip_height - peg_top == pytest.approx(10.0)


@pytest.mark.parametrize("layout", LAYOUT_NAMES)
def test_region_a_inside_workspace_and_off_board(layout):
    dims = scene_dimensions(layout)
    ax0, ay0, ax1, ay1 = dims.layout.region_a
    wx0, wy0, wx1, wy1 = dims.layout.workspace
    assert wx0 <= ax0 < ax1 <= wx1 and wy0 <= ay0 < ay1 <= wy1
    assert ax0 > dims.board.center[0] + dims.board.size[0] / 2  # beside the board
    for index in dims.layout.positions:
        px, py = dims.layout.pegs[index]
        assert wx0 < px < wx1 and wy0 < py < wy1
