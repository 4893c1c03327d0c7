"""The generated cell URDF loads in pinocchio and agrees with the DH kinematics and the geometry."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
from twinfit_core import se3
from twinfit_core.cell.config import ARMS, BoxObstacle, default_cell_config
from twinfit_core.cell.geometry import arm_capsules
from twinfit_core.cell.urdf import cell_urdf, link_in_dh_frames, write_cell_urdf
from twinfit_core.kinematics.ur5e import JOINT_NAMES, fk, fk_frames

UR_LINKS = ("base_link", "base", "base_link_inertia", "shoulder_link", "upper_arm_link", "forearm_link",
            "wrist_1_link", "wrist_2_link", "wrist_3_link", "flange", "tool0")


@pytest.fixture(scope="module")
def cell():
    cfg = default_cell_config()
    cfg = type(cfg)(left=cfg.left, right=cfg.right, table=cfg.table,
                    tool=type(cfg.tool)(tcp_xyz=(0.01, -0.02, 0.17), tcp_rpy=(0.1, -0.2, 0.3)),
                    obstacles=(BoxObstacle("post", (0.05, 0.05, 0.4), (0.0, 0.45, 0.2), (0.0, 0.0, 0.3)),))
    xml = cell_urdf(cfg)
    model = pin.buildModelFromXML(xml)
    return cfg, xml, model


def _q(model, qa):
    q = pin.neutral(model)
    for a, arm in enumerate(ARMS):
        for j, name in enumerate(JOINT_NAMES):
            q[model.joints[model.getJointId(f"{arm}_{name}")].idx_q] = qa[a, j]
    return q


def test_names_follow_the_ur_and_robotiq_drivers(cell):
    _, xml, model = cell
    root = ET.fromstring(xml)
    links = {e.get("name") for e in root.iter("link")}
    joints = {e.get("name"): e.get("type") for e in root.iter("joint")}
    for arm in ARMS:
        for link in (*UR_LINKS, "tcp", "robotiq_85_base_link"):
            assert f"{arm}_{link}" in links
        for name in JOINT_NAMES:
            assert joints[f"{arm}_{name}"] == "revolute"
        assert joints[f"{arm}_robotiq_85_left_knuckle_joint"] == "revolute"
    assert {"world", "table", "obstacle_post"} <= links
    assert model.nq == 14  # 2 x (6 arm joints + knuckle)


def test_pinocchio_tool0_and_tcp_equal_base_pose_times_dh_fk(cell):
    cfg, _, model = cell
    data = model.createData()
    rng = np.random.default_rng(3)
    for _ in range(25):
        qa = rng.uniform(-2 * math.pi, 2 * math.pi, (2, 6))
        pin.forwardKinematics(model, data, _q(model, qa))
        pin.updateFramePlacements(model, data)
        for a, arm in enumerate(ARMS):
            base = cfg.arm(arm).base_pose
            tool0 = data.oMf[model.getFrameId(f"{arm}_tool0")].homogeneous
            tcp = data.oMf[model.getFrameId(f"{arm}_tcp")].homogeneous
            np.testing.assert_allclose(tool0, base @ fk(qa[a]), atol=1e-9)
            np.testing.assert_allclose(tcp, base @ fk(qa[a], tool=cfg.tool.tool0_tcp), atol=1e-9)
            # the UR convention: base = DH frame 0, base_link = base turned by pi about z
            np.testing.assert_allclose(data.oMf[model.getFrameId(f"{arm}_base")].homogeneous, base, atol=1e-10)
            np.testing.assert_allclose(data.oMf[model.getFrameId(f"{arm}_base_link")].homogeneous,
                                       base @ se3.make(se3.rot_z(math.pi), np.zeros(3)), atol=1e-10)
            # the ROS-I flange link: x along the tool axis
            flange = data.oMf[model.getFrameId(f"{arm}_flange")].homogeneous
            np.testing.assert_allclose(flange[:3, 0], tool0[:3, 2], atol=1e-9)


def test_link_frames_are_fixed_offsets_of_the_dh_frames(cell):
    cfg, _, model = cell
    data = model.createData()
    offsets = link_in_dh_frames()
    frame_of = {"base_link_inertia": 0, "shoulder_link": 1, "upper_arm_link": 2, "forearm_link": 3,
                "wrist_1_link": 4, "wrist_2_link": 5, "wrist_3_link": 6}
    qa = np.random.default_rng(5).uniform(-3, 3, (2, 6))
    pin.forwardKinematics(model, data, _q(model, qa))
    pin.updateFramePlacements(model, data)
    for a, arm in enumerate(ARMS):
        dh = cfg.arm(arm).base_pose @ fk_frames(qa[a])
        for link, f in frame_of.items():
            np.testing.assert_allclose(data.oMf[model.getFrameId(f"{arm}_{link}")].homogeneous,
                                       dh[f] @ offsets[link], atol=1e-9)


def test_collision_geometry_in_the_urdf_is_the_capsule_model(cell):
    """Pinocchio's geometry placements (URDF route) = the capsules placed with the DH frames."""
    cfg, xml, model = cell
    geom = pin.buildGeomFromUrdfString(model, xml, pin.GeometryType.COLLISION)
    data, gdata = model.createData(), None
    gdata = pin.GeometryData(geom)
    qa = np.random.default_rng(9).uniform(-3, 3, (2, 6))
    pin.updateGeometryPlacements(model, data, geom, gdata, _q(model, qa))
    objects = {o.name: (o, gdata.oMg[i].homogeneous) for i, o in enumerate(geom.geometryObjects)}
    checked = 0
    for a, arm in enumerate(ARMS):
        frames = cfg.arm(arm).base_pose @ fk_frames(qa[a])
        per_link: dict[str, int] = {}
        for cap in arm_capsules(cfg.tool.tool0_tcp, cfg.gripper.default_opening):
            k = per_link.get(cap.link, 0)
            per_link[cap.link] = k + 3
            cyl, T_cyl = objects[f"{arm}_{cap.link}_{k}"]
            _, T_s0 = objects[f"{arm}_{cap.link}_{k + 1}"]
            _, T_s1 = objects[f"{arm}_{cap.link}_{k + 2}"]
            F = frames[cap.frame]
            p0 = F[:3, :3] @ cap.p0 + F[:3, 3]
            p1 = F[:3, :3] @ cap.p1 + F[:3, 3]
            assert cyl.geometry.radius == pytest.approx(cap.radius)
            assert 2 * cyl.geometry.halfLength == pytest.approx(cap.length)
            np.testing.assert_allclose(T_cyl[:3, 3], (p0 + p1) / 2, atol=1e-9)
            np.testing.assert_allclose(T_cyl[:3, 2], (p1 - p0) / cap.length, atol=1e-9)
            np.testing.assert_allclose(T_s0[:3, 3], p0, atol=1e-9)
            np.testing.assert_allclose(T_s1[:3, 3], p1, atol=1e-9)
            checked += 1
    assert checked == 2 * len(arm_capsules(cfg.tool.tool0_tcp, 0.085))
    table, T_table = objects["table_0"]
    np.testing.assert_allclose(T_table[:3, 3], [0, 0, -cfg.table.height / 2])
    _, T_post = objects["obstacle_post_0"]
    np.testing.assert_allclose(T_post, cfg.obstacles[0].pose, atol=1e-12)


def test_write_cell_urdf_is_atomic_and_loadable(tmp_path):
    path = write_cell_urdf(default_cell_config(), tmp_path / "cell.urdf")
    assert path.read_text().startswith("<?xml")
    assert not list(tmp_path.glob(".*tmp"))
    assert pin.buildModelFromUrdf(str(path)).nq == 14


def test_shipped_cell_urdf_is_generated_from_the_shipped_cell_yaml():
    from pathlib import Path

    from twinfit_core.cell.config import load_cell_config

    config_dir = Path(__file__).resolve().parents[4] / "config"
    expected = cell_urdf(load_cell_config(config_dir / "cell.yaml"))
    shipped = (config_dir / "cell.urdf").read_text()
    # the same elements and names; numbers to 1e-9 (a nanometre, a nanoradian): another machine's
    # arithmetic may round the last digit of the written numbers the other way
    assert _urdf_tokens(shipped)[0] == _urdf_tokens(expected)[0], \
        "config/cell.urdf is stale: regenerate with twinfit_core.cell.urdf.write_cell_urdf"
    np.testing.assert_allclose(_urdf_tokens(shipped)[1], _urdf_tokens(expected)[1], rtol=0, atol=1e-9,
                               err_msg="config/cell.urdf is stale: regenerate with write_cell_urdf")


def _urdf_tokens(xml: str) -> tuple[list[str], np.ndarray]:
    """The URDF's text with every number replaced by ``#``, and the numbers in order."""
    import re

    number = re.compile(r"(?<![\w.])-?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?(?![\w.])")
    return number.sub("#", xml).split(), np.array([float(m) for m in number.findall(xml)])


def test_cell_urdf_numbers_are_the_same_on_every_machine():
    """The written numbers are rounded far above the last bit: a last-bit change of every input
    value leaves the text as it was, except where a value lies on a rounding boundary."""
    from twinfit_core.cell import urdf

    values = np.random.default_rng(0).uniform(-4, 4, 2000)
    nudged = np.nextafter(values, np.inf)
    same = sum(urdf._g(a) == urdf._g(b) for a, b in zip(values, nudged, strict=True))
    assert same >= len(values) - 2
    assert urdf._g(3e-16) == urdf._g(-2e-15) == "0"
    assert float(urdf._g(np.pi)) == pytest.approx(np.pi, abs=1e-11)
