"""The leg's URDF: a valid tree for robot_state_publisher that matches the leg parameters."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from dcdea_ros import urdf_gen
from msg_defs import interface as api
from sim_core.params import apply_overrides
from sim_core.scene import load_scene

ROOT = Path(__file__).resolve().parent.parent
COMMITTED = ROOT / urdf_gen.URDF_FILE


def parse(text: str) -> ET.Element:
    return ET.fromstring(text)


def vec(s: str) -> np.ndarray:
    return np.array([float(v) for v in s.split()])


def rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation matrix."""
    a = axis / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def forward_kinematics(robot: ET.Element, positions: dict[str, float],
                       root: str = api.BASE_FRAME_ID) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """World pose (R, p) of every link, as robot_state_publisher computes it (mimic joints included)."""
    joints = {j.get("name"): j for j in robot.iter("joint")}

    def q(j: ET.Element) -> float:
        m = j.find("mimic")
        if m is not None:
            return float(m.get("multiplier", 1)) * positions[m.get("joint")] + float(m.get("offset", 0))
        return positions.get(j.get("name"), 0.0)

    children = {j.find("parent").get("link"): [] for j in joints.values()}
    for j in joints.values():
        children[j.find("parent").get("link")].append(j)
    poses = {root: (np.eye(3), np.zeros(3))}
    stack = [root]
    while stack:
        link = stack.pop()
        R, p = poses[link]
        for j in children.get(link, []):
            o = j.find("origin")
            assert o.get("rpy") in (None, "0 0 0")
            p_j = p + R @ vec(o.get("xyz"))
            axis = vec(j.find("axis").get("xyz")) if j.find("axis") is not None else np.array([1.0, 0, 0])
            if j.get("type") == "revolute":
                R_j, p_child = R @ rot(axis, q(j)), p_j
            elif j.get("type") == "prismatic":
                R_j, p_child = R, p_j + R @ axis * q(j)
            else:
                R_j, p_child = R, p_j
            child = j.find("child").get("link")
            poses[child] = (R_j, p_child)
            stack.append(child)
    return poses


def test_committed_urdf_is_generated_from_the_scene_parameters():
    expected = urdf_gen.generate_urdf(load_scene(urdf_gen.DEFAULT_SCENE).params)
    assert COMMITTED.read_text() == expected, "run: python -m dcdea_ros.urdf_gen -o urdf/dcdea_leg.urdf"


def test_urdf_is_a_valid_tree_for_robot_state_publisher():
    robot = parse(COMMITTED.read_text())
    assert robot.tag == "robot" and robot.get("name")
    links = [link.get("name") for link in robot.iter("link")]
    assert len(links) == len(set(links))
    joints = list(robot.iter("joint"))
    assert len({j.get("name") for j in joints}) == len(joints)
    children = [j.find("child").get("link") for j in joints]
    assert len(children) == len(set(children)), "a link with two parents"
    roots = set(links) - set(children)
    assert roots == {api.BASE_FRAME_ID}, "exactly one root: the actuator housing"
    for j in joints:
        assert j.find("parent").get("link") in links and j.find("child").get("link") in links
        assert j.get("type") in ("revolute", "prismatic", "fixed", "continuous")
        if j.get("type") in ("revolute", "prismatic"):
            lim = j.find("limit")
            assert lim is not None and float(lim.get("effort")) > 0 and float(lim.get("velocity")) > 0
            assert float(lim.get("lower")) < float(lim.get("upper"))
            assert abs(np.linalg.norm(vec(j.find("axis").get("xyz"))) - 1) < 1e-12
        m = j.find("mimic")
        if m is not None:
            assert m.get("joint") in {k.get("name") for k in joints} and m.get("joint") != j.get("name")
    for link in robot.iter("link"):
        inertial = link.find("inertial")
        assert float(inertial.find("mass").get("value")) >= 0
        inertia = inertial.find("inertia")
        ixx, iyy, izz = (float(inertia.get(k)) for k in ("ixx", "iyy", "izz"))
        assert ixx > 0 and iyy > 0 and izz > 0 and ixx + iyy >= izz and iyy + izz >= ixx  # triangle inequality


def test_the_driven_joints_are_the_ones_the_device_publishes():
    robot = parse(COMMITTED.read_text())
    free = {j.get("name") for j in robot.iter("joint")
            if j.get("type") != "fixed" and j.find("mimic") is None}
    assert free == {api.KNEE_JOINT_NAME, api.ROD_JOINT_NAME}  # joint_states and dcdea/rod_state


def test_masses_and_lengths_match_the_leg_parameters():
    params = load_scene(urdf_gen.DEFAULT_SCENE).params
    leg = params.leg
    robot = parse(COMMITTED.read_text())
    mass = {link.get("name"): float(link.find("inertial/mass").get("value")) for link in robot.iter("link")}
    assert mass["thigh"] == pytest.approx(leg.thigh_mass_kg, rel=1e-5)
    assert mass["shank"] == pytest.approx(leg.shank_mass_kg, rel=1e-5)
    assert mass["foot"] == pytest.approx(leg.foot_mass_kg, rel=1e-5)
    assert mass[api.BASE_FRAME_ID] == pytest.approx(leg.body_mass_kg, rel=1e-5)
    assert mass["dcdea_rod"] == pytest.approx(params.load.rod_mass_kg, rel=1e-5)
    poses = forward_kinematics(robot, {api.KNEE_JOINT_NAME: leg.knee_flexion_at_rest_rad})
    hip, knee, ankle = (poses[n][1] for n in ("thigh", "shank", "foot"))
    assert np.linalg.norm(knee - hip) == pytest.approx(leg.thigh_length_m, rel=1e-6)
    assert np.linalg.norm(ankle - knee) == pytest.approx(leg.shank_length_m, rel=1e-6)
    foot = robot.find("link[@name='foot']/visual/geometry/box").get("size").split()
    assert float(foot[0]) == pytest.approx(leg.foot_length_m, rel=1e-5)


@pytest.mark.parametrize("q", [0.2, 0.9, 1.6, 2.4])
def test_body_upright_foot_flat_hip_above_ankle(q):
    """The kinematics of sim_core's leg: foot flat, hip on a vertical guide above the ankle."""
    robot = parse(COMMITTED.read_text())
    leg = load_scene(urdf_gen.DEFAULT_SCENE).params.leg
    poses = forward_kinematics(robot, {api.KNEE_JOINT_NAME: q})
    R_foot, ankle = poses["foot"]
    np.testing.assert_allclose(R_foot, np.eye(3), atol=1e-9)  # foot flat
    assert ankle[0] == pytest.approx(0.0, abs=1e-9)  # ankle under the hip
    # the knee moves forward (towards the toe, +x) as it flexes; hip height follows the flexion
    assert poses["shank"][1][0] > 0
    expected_height = math.sqrt(leg.thigh_length_m ** 2 + leg.shank_length_m ** 2
                                + 2 * leg.thigh_length_m * leg.shank_length_m * math.cos(q))
    assert -ankle[2] == pytest.approx(expected_height, rel=1e-9)


def test_unequal_segments_are_exact_at_the_rest_flexion():
    params = apply_overrides(load_scene(urdf_gen.DEFAULT_SCENE).params,
                             {"leg.thigh_length_m": 0.08, "leg.shank_length_m": 0.05})
    robot = parse(urdf_gen.generate_urdf(params))
    poses = forward_kinematics(robot, {api.KNEE_JOINT_NAME: params.leg.knee_flexion_at_rest_rad})
    assert poses["foot"][1][0] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(poses["foot"][0], np.eye(3), atol=1e-9)


def _movable_unmimicked(robot: ET.Element) -> set[str]:
    return {j.get("name") for j in robot.iter("joint") if j.get("type") != "fixed" and j.find("mimic") is None}


def _root_link(robot: ET.Element) -> str:
    children = {j.find("child").get("link") for j in robot.iter("joint")}
    roots = [link.get("name") for link in robot.iter("link") if link.get("name") not in children]
    assert len(roots) == 1, roots
    return roots[0]


@pytest.mark.parametrize("namespace", ["", "leg_left", "/robots/leg_right"])
def test_prefixed_urdf_names_are_the_names_the_device_publishes(namespace):
    """device_setup: the sim_node's prefixes and the URDF agree (the published names come from
    msg_defs.convert, checked against a real node in tests/ros/test_tf_names.py)."""
    from msg_defs.convert import output_messages
    d = urdf_gen.device_setup(namespace)
    robot = parse(d["robot_description"])
    prefix = d["prefix"]
    assert prefix == (namespace.strip("/") + "/" if namespace else "")
    names = {link.get("name") for link in robot.iter("link")} | {j.get("name") for j in robot.iter("joint")}
    assert all(n.startswith(prefix) for n in names)
    values = {label: 0.1 for label, _ in api.STATE_FIELDS}
    msgs = output_messages(values, 0, True, d["sim_params"]["joint_prefix"], d["sim_params"]["frame_prefix"])
    published = set(msgs["joint_states"].name) | set(msgs["rod_state"].name)
    assert published == _movable_unmimicked(robot)  # every driven joint has a state, and only those
    rod = next(j for j in robot.iter("joint") if j.get("name") == msgs["rod_state"].name[0])
    assert msgs["rod_state"].header.frame_id == rod.find("parent").get("link") == _root_link(robot)
    for mimic in robot.iter("mimic"):
        assert mimic.get("joint") in set(msgs["joint_states"].name)
    # the same kinematics as the unprefixed URDF
    plain = parse(urdf_gen.generate_urdf(load_scene(urdf_gen.DEFAULT_SCENE).params))
    fk_plain = forward_kinematics(plain, {api.KNEE_JOINT_NAME: 1.0, api.ROD_JOINT_NAME: 0.001})
    fk = forward_kinematics(robot, {prefix + api.KNEE_JOINT_NAME: 1.0, prefix + api.ROD_JOINT_NAME: 0.001},
                            root=prefix + api.BASE_FRAME_ID)
    assert len(fk) == len(fk_plain) == 5
    for link, (R, p) in fk_plain.items():
        np.testing.assert_allclose(fk[prefix + link][1], p, atol=1e-12)
