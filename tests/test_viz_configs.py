"""The shipped RViz config and Foxglove layout: valid files that show the topics the nodes publish,
installed with twinfit_bringup."""

from __future__ import annotations

import json

import yaml
from conftest import INSTALL, REPO

RVIZ = REPO / "config" / "twinfit.rviz"
FOXGLOVE = REPO / "config" / "foxglove-layout.json"


def test_rviz_config_loads_and_names_the_topics():
    config = yaml.safe_load(RVIZ.read_text())
    manager = config["Visualization Manager"]
    assert manager["Global Options"]["Fixed Frame"] == "world"
    displays = {d["Class"].split("/")[-1]: d for d in manager["Displays"]}
    assert {"TF", "MarkerArray", "PoseArray", "RobotModel"} <= set(displays)
    assert displays["TF"]["Enabled"] is True
    assert displays["RobotModel"]["Enabled"] is False
    for kind, topic in (("MarkerArray", "/twinfit/markers"), ("PoseArray", "/twinfit/relative_path")):
        sub = displays[kind]["Topic"]
        assert sub["Value"] == topic
        assert sub["Durability Policy"] == "Transient Local", f"{topic} is latched: a plan made before RViz started"


def test_foxglove_layout_parses_and_names_the_topics():
    layout = json.loads(FOXGLOVE.read_text())
    panels = layout["configById"]
    kinds = {key.split("!")[0]: value for key, value in panels.items()}
    assert {"3D", "Plot", "RawMessages"} <= set(kinds)
    assert {"/tf_static", "/twinfit/markers"} <= set(kinds["3D"]["topics"])
    assert kinds["3D"]["followTf"] == "world"
    paths = [p["value"] for p in kinds["Plot"]["paths"]]
    assert paths and all(p.startswith("/joint_states.position[") for p in paths)
    assert kinds["RawMessages"]["topicPath"].startswith("/twinfit/")

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)  # every panel placed, none missing


def test_bringup_installs_both():
    share = INSTALL / "twinfit_bringup" / "share" / "twinfit_bringup" / "config"
    for path in (RVIZ, FOXGLOVE):
        installed = share / path.name
        assert installed.is_file(), f"{installed} missing: rebuild twinfit_bringup"
        assert installed.read_text() == path.read_text()
