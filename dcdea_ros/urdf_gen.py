"""URDF of the three-segment leg (thigh, shank, foot) and the actuator rod, from the leg parameters.

Kinematics follow ``sim_core.params.Leg``: the body (root link ``dcdea_base``, the actuator
housing, carrying ``body_mass_kg``) rides a vertical guide above the ankle, the foot stays flat
on the ground, and the knee flexion ``q`` (0 = straight leg) is the only driven joint
(``knee_joint``, published on ``joint_states``).  The hip and ankle are ``mimic`` joints of the
knee so that ``robot_state_publisher`` keeps the body upright and the foot flat:
hip = ``beta(q)``, ankle = ``alpha(q)`` with ``alpha + beta = q``.  For equal thigh and shank
(the default) ``alpha = beta = q/2`` exactly; otherwise the mimic ratios are those at the rest
flexion ``knee_flexion_at_rest_rad`` (URDF mimic joints are linear).

Frames: x forward (towards the toe), z up, joints rotate about y.  The prismatic
``dcdea_rod_joint`` (position = stroke, published on ``dcdea/rod_state``) moves the rod link
along z in the housing.  Link masses are lumped on slender-rod inertias; joint effort and
velocity limits are nominal (URDF requires them; the simulator enforces the physics).

Several devices in one TF tree: ``--joint-prefix J --frame-prefix F`` prefixes every joint
name with J and every link name with F; run the device's sim_node with ``joint_prefix:=J
frame_prefix:=F`` (the names it publishes are ``msg_defs.interface.device_names``) and its
robot_state_publisher with this URDF (``launch/leg_rsp.launch.py`` does both per device).

Run ``python -m dcdea_ros.urdf_gen [--scene NAME] [-o urdf/dcdea_leg.urdf]`` to regenerate the
committed (unprefixed) file (a test fails when it drifts from the parameters).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

from msg_defs.interface import (ANKLE_JOINT_NAME, BASE_FRAME_ID, HIP_JOINT_NAME, KNEE_JOINT_NAME, LEG_LINK_NAMES,
                                 ROD_JOINT_NAME, ROD_LINK_NAME)

__all__ = ["LegGeometry", "leg_geometry", "generate_urdf", "main", "DEFAULT_SCENE", "URDF_FILE", "device_prefix",
           "device_setup"]

#: The scene whose leg the committed URDF describes.
DEFAULT_SCENE = "leg_energy_recovery"
#: Path of the committed URDF, relative to the repository root (installed to share/dcdea_ros/urdf/).
URDF_FILE = "urdf/dcdea_leg.urdf"

# the names the device publishes (msg_defs.interface: no ROS imports)
KNEE_JOINT = KNEE_JOINT_NAME
ROD_JOINT = ROD_JOINT_NAME
BASE_LINK = BASE_FRAME_ID


@dataclass(frozen=True)
class LegGeometry:
    """What the URDF needs from ``sim_core.params.Leg`` [m, kg, rad]."""

    thigh_length_m: float
    shank_length_m: float
    foot_length_m: float
    ankle_height_m: float
    body_mass_kg: float
    thigh_mass_kg: float
    shank_mass_kg: float
    foot_mass_kg: float
    knee_flexion_at_rest_rad: float
    rod_mass_kg: float = 0.002
    rod_height_m: float = 0.026


def leg_geometry(params: Any) -> LegGeometry:
    """LegGeometry from ``sim_core.params.ModelParams`` (or a bare ``Leg``)."""
    leg = getattr(params, "leg", params)
    extra = {}
    if hasattr(params, "load"):
        extra["rod_mass_kg"] = float(params.load.rod_mass_kg)
    if hasattr(params, "geometry"):
        extra["rod_height_m"] = float(params.geometry.rod_height_m)
    names = [f for f in LegGeometry.__dataclass_fields__ if f not in ("rod_mass_kg", "rod_height_m")]
    return LegGeometry(**{n: float(getattr(leg, n)) for n in names}, **extra)


def mimic_ratios(g: LegGeometry) -> tuple[float, float]:
    """(hip, ankle) multipliers of the knee angle: beta(q0)/q0 and alpha(q0)/q0."""
    l1, l2, q = g.thigh_length_m, g.shank_length_m, g.knee_flexion_at_rest_rad
    if math.isclose(l1, l2):
        return 0.5, 0.5
    dist = math.sqrt(l1 * l1 + l2 * l2 + 2 * l1 * l2 * math.cos(q))  # hip-ankle distance
    alpha = math.asin(l1 * math.sin(q) / dist)  # shank from vertical, at the ankle
    return (q - alpha) / q, alpha / q


def _rod_inertia(m: float, length: float, radius: float = 0.003) -> str:
    ixx = m * (3 * radius * radius + length * length) / 12.0
    izz = m * radius * radius / 2.0
    return (f'<inertia ixx="{ixx:.6e}" ixy="0" ixz="0" iyy="{ixx:.6e}" iyz="0" izz="{izz:.6e}"/>')


def _box_inertia(m: float, x: float, y: float, z: float) -> str:
    return (f'<inertia ixx="{m * (y * y + z * z) / 12:.6e}" ixy="0" ixz="0" '
            f'iyy="{m * (x * x + z * z) / 12:.6e}" iyz="0" izz="{m * (x * x + y * y) / 12:.6e}"/>')


def _link(name: str, mass: float, com_z: float, inertia: str, visual: str, com_x: float = 0.0) -> str:
    return f"""  <link name="{name}">
    <inertial>
      <origin xyz="{com_x:.6g} 0 {com_z:.6g}" rpy="0 0 0"/>
      <mass value="{mass:.6g}"/>
      {inertia}
    </inertial>
    <visual>
      {visual}
    </visual>
    <collision>
      {visual}
    </collision>
  </link>
"""


def _cyl(length: float, radius: float = 0.003, z: float | None = None) -> str:
    z = -length / 2 if z is None else z
    return (f'<origin xyz="0 0 {z:.6g}" rpy="0 0 0"/>\n'
            f'      <geometry><cylinder radius="{radius}" length="{length:.6g}"/></geometry>')


def _mimic_joint(name: str, parent: str, child: str, z: str, multiplier: float, limit: str,
                 knee: str = KNEE_JOINT) -> str:
    """A revolute joint about -y that follows the knee (the hip and the ankle of the leg)."""
    return f"""  <joint name="{name}" type="revolute">
    <parent link="{parent}"/>
    <child link="{child}"/>
    <origin xyz="0 0 {z}" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="3.14159" {limit}/>
    <mimic joint="{knee}" multiplier="{multiplier:.9g}" offset="0"/>
  </joint>
"""


def generate_urdf(params: Any, robot_name: str = "dcdea_leg", joint_prefix: str = "", frame_prefix: str = "") -> str:
    """URDF text for ``params`` (ModelParams, Leg or LegGeometry); joint names prefixed with
    ``joint_prefix``, link names with ``frame_prefix`` (see the module doc)."""
    g = params if isinstance(params, LegGeometry) else leg_geometry(params)
    base, rod = frame_prefix + BASE_LINK, frame_prefix + ROD_LINK_NAME
    thigh, shank, foot = (frame_prefix + n for n in LEG_LINK_NAMES)
    knee, rod_joint = joint_prefix + KNEE_JOINT, joint_prefix + ROD_JOINT
    hip_k, ankle_k = mimic_ratios(g)
    l1, l2, lf = g.thigh_length_m, g.shank_length_m, g.foot_length_m
    body = 0.02
    links = [
        _link(base, g.body_mass_kg, 0.0, _box_inertia(g.body_mass_kg, body, body, body),
              f'<origin xyz="0 0 0" rpy="0 0 0"/>\n      <geometry><box size="{body} {body} {body}"/></geometry>'),
        _link(rod, g.rod_mass_kg, 0.0, _rod_inertia(g.rod_mass_kg, g.rod_height_m, 0.002),
              _cyl(g.rod_height_m, 0.002, 0.0)),
        _link(thigh, g.thigh_mass_kg, -l1 / 2, _rod_inertia(g.thigh_mass_kg, l1), _cyl(l1)),
        _link(shank, g.shank_mass_kg, -l2 / 2, _rod_inertia(g.shank_mass_kg, l2), _cyl(l2)),
        _link(foot, g.foot_mass_kg, -g.ankle_height_m / 2,
              _box_inertia(g.foot_mass_kg, lf, 0.01, max(g.ankle_height_m, 1e-3)),
              f'<origin xyz="{lf / 2:.6g} 0 {-g.ankle_height_m / 2:.6g}" rpy="0 0 0"/>\n'
              f'      <geometry><box size="{lf:.6g} 0.01 {max(g.ankle_height_m, 1e-3):.6g}"/></geometry>',
              com_x=lf / 2),
    ]
    limit = 'effort="10" velocity="100"'
    joints = f"""  <joint name="{rod_joint}" type="prismatic">
    <parent link="{base}"/>
    <child link="{rod}"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="{-g.rod_height_m / 2:.6g}" upper="{g.rod_height_m / 2:.6g}" {limit}/>
  </joint>
"""
    joints += _mimic_joint(joint_prefix + HIP_JOINT_NAME, base, thigh, "0", hip_k, limit, knee)
    joints += f"""  <joint name="{knee}" type="revolute">
    <parent link="{thigh}"/>
    <child link="{shank}"/>
    <origin xyz="0 0 {-l1:.6g}" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="3.0" {limit}/>
    <dynamics damping="0" friction="0"/>
  </joint>
"""
    joints += _mimic_joint(joint_prefix + ANKLE_JOINT_NAME, shank, foot, f"{-l2:.6g}", ankle_k, limit, knee)
    return (f'<?xml version="1.0"?>\n'
            f'<!-- Generated by dcdea_ros.urdf_gen from the leg parameters; do not edit by hand. -->\n'
            f'<robot name={quoteattr(robot_name)}>\n' + "".join(links) + joints + "</robot>\n")


def device_prefix(namespace: str) -> str:
    """The joint and frame prefix of the device under ``namespace`` in a shared TF tree:
    ``leg_left/`` for ``/leg_left`` (TF's usual ``frame_prefix`` form), ``""`` for none."""
    ns = namespace.strip("/")
    return f"{ns}/" if ns else ""


def device_setup(namespace: str, scene: str = DEFAULT_SCENE) -> dict[str, Any]:
    """What a launch file needs for one device (ROS-free, so tests run it): the sim_node
    parameters that name its joints and frames, and the URDF with the same names for its
    robot_state_publisher."""
    from sim_core.scene import load_scene

    prefix = device_prefix(namespace)
    return {"namespace": namespace.strip("/"), "prefix": prefix,
            "sim_params": {"scene": scene, "joint_prefix": prefix, "frame_prefix": prefix},
            "robot_description": generate_urdf(load_scene(scene).params, joint_prefix=prefix, frame_prefix=prefix)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=DEFAULT_SCENE, help="scene whose leg parameters to use")
    ap.add_argument("-o", "--output", default="-", help="output file ('-' = stdout)")
    ap.add_argument("--joint-prefix", default="", help="prefix of every joint name (sim_node's joint_prefix)")
    ap.add_argument("--frame-prefix", default="", help="prefix of every link name (sim_node's frame_prefix)")
    args = ap.parse_args(argv)
    from sim_core.scene import load_scene

    text = generate_urdf(load_scene(args.scene).params, joint_prefix=args.joint_prefix,
                         frame_prefix=args.frame_prefix)
    if args.output == "-":
        sys.stdout.write(text)
    else:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
