"""Node parameter files, generated docs, launch files and package metadata, checked without DDS."""

import ast
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

from dcdea_ros.controller_node import CONTROLLER_PARAMS, waveform_from_params, preset_values
from dcdea_ros.sim_node import SIM_PARAMS
from sim_core.params import parameter_specs
from sim_core.waveforms import PRESETS

REPO = Path(__file__).resolve().parents[1]
SCHEMAS = {"dcdea_sim": SIM_PARAMS, "dcdea_controller": CONTROLLER_PARAMS}
MODEL = {s.path: s for s in parameter_specs()}


def _check(params_yaml: Path):
    data = yaml.safe_load(params_yaml.read_text())
    assert isinstance(data, dict) and data, params_yaml
    for node_key, body in data.items():
        node = node_key.rsplit("/", 1)[-1]
        assert node in SCHEMAS, f"{params_yaml.name}: unknown node {node_key}"
        schema = {p.name: p for p in SCHEMAS[node]}
        for name, value in body["ros__parameters"].items():
            if node == "dcdea_sim" and name in MODEL:
                spec = MODEL[name]
                assert spec.min is None or value >= spec.min
                assert spec.max is None or value <= spec.max
                continue
            assert name in schema, f"{params_yaml.name}: {node}.{name} is not a parameter"
            p = schema[name]
            assert type(value) is type(p.default), f"{params_yaml.name}: {name} has type {type(value).__name__}"
            if p.min is not None:
                assert value >= p.min, name
            if p.max is not None:
                assert value <= p.max, name
            if p.choices:
                assert value in p.choices, name


@pytest.mark.parametrize("path", sorted((REPO / "config" / "ros").glob("*.yaml")), ids=lambda p: p.name)
def test_node_params_files_are_valid(path):
    _check(path)


def test_params_check_catches_an_unknown_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**/dcdea_sim:\n  ros__parameters:\n    publish_rate: 10.0\n")
    with pytest.raises(AssertionError):
        _check(bad)


def test_nodes_doc_is_generated():
    from dcdea_ros.nodes_doc import render
    assert (REPO / "docs" / "ROS_NODES.md").read_text() == render(), \
        "docs/ROS_NODES.md is stale: python -m dcdea_ros.nodes_doc --write docs/ROS_NODES.md"


def test_parameter_defaults_lie_in_their_ranges():
    for params in SCHEMAS.values():
        for p in params:
            if p.min is not None:
                assert p.default >= p.min, p.name
            if p.max is not None:
                assert p.default <= p.max, p.name
            if p.choices:
                assert p.default in p.choices, p.name


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_controller_presets_round_trip(name):
    assert waveform_from_params(preset_values(name)) == PRESETS[name]


def test_launch_files_use_only_plain_launch_ros_nodes_and_installed_files():
    from setup_entry_points import executables
    for path in sorted((REPO / "launch").glob("*.launch.py")):
        tree = ast.parse(path.read_text())
        imports = {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        imports |= {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        assert imports <= {"launch", "launch_ros", "ament_index_python", "os", "dcdea_ros"}, (path.name, imports)
        for call in (n for n in ast.walk(tree) if isinstance(n, ast.Call)):
            kws = {kw.arg: kw.value for kw in call.keywords}
            package = kws.get("package")
            if "executable" in kws and isinstance(package, ast.Constant) and package.value == "dcdea_ros":
                assert kws["executable"].value in executables(), (path.name, kws["executable"].value)
            if getattr(call.func, "id", None) == "DeclareLaunchArgument":
                assert "description" in kws, (path.name, ast.unparse(call))
        for cfg in re.findall(r'"(\w+\.yaml)"', path.read_text()):
            assert (REPO / "config" / "ros" / cfg).exists(), (path.name, cfg)
        for rviz in re.findall(r'"(\w+\.rviz)"', path.read_text()):
            assert (REPO / "rviz" / rviz).exists(), (path.name, rviz)


def test_launch_files_declare_their_arguments_and_two_devices_passes_them_on():
    """two_devices takes namespaces, scene and controller rate; devices.launch.py declares every
    argument two_devices passes to it."""
    def declared(path):
        text = (REPO / "launch" / path).read_text()
        return (set(re.findall(r'\("(\w+)", "[^"]*", "', text))
                | set(re.findall(r'DeclareLaunchArgument\("(\w+)"', text)))
    two, devices = declared("two_devices.launch.py"), declared("devices.launch.py")
    assert {"namespaces", "scene", "controller_rate_hz"} <= two <= devices, (two, devices)


def test_package_xml_declares_what_the_launch_files_import():
    root = ET.parse(REPO / "package.xml").getroot()
    deps = {e.text for e in root.findall("exec_depend")}
    for path in sorted((REPO / "launch").glob("*.launch.py")):
        tree = ast.parse(path.read_text())
        mods = {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        assert mods - {"os", "dcdea_ros"} <= deps, (path.name, mods - deps)
    assert "robot_state_publisher" in deps


def test_package_xml_format_3_ament_python_with_run_deps():
    root = ET.parse(REPO / "package.xml").getroot()
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == "dcdea_ros"
    assert root.find("export/build_type").text == "ament_python"
    deps = {e.text for e in root.findall("exec_depend")}
    for needed in ("rclpy", "std_msgs", "sensor_msgs", "rosgraph_msgs", "diagnostic_msgs", "std_srvs",
                   "python3-numpy", "python3-scipy", "python3-yaml"):
        assert needed in deps, needed
    # every ROS message package the interface uses is a run dependency
    from msg_defs.interface import SERVICES, TOPICS
    for t in list(TOPICS) + list(SERVICES):
        assert t.type_name.split("/")[0] in deps, t.type_name


def test_ros_requirements_list_every_wheel_the_nodes_import():
    from setup_entry_points import ros_extra
    req = ros_extra()  # setup.py's extra 'ros' is read from this same file
    assert set(req) >= {"ros-rclpy", "ros-std-msgs", "ros-sensor-msgs", "ros-rmw-fastrtps-cpp",
                        "ros-rosgraph-msgs", "ros-diagnostic-msgs", "ros-std-srvs"}


def test_recorder_help_schema_matches_the_recorders_declarations():
    """RECORDER_PARAMS (recorder --help, docs/ROS_NODES.md) names what Recorder.__init__ declares,
    with the same defaults (an empty string array is declared as [""], read as empty)."""
    from dcdea_ros.bag_io import DEFAULT_CHUNK_INTERVAL_S
    from dcdea_ros.ros_params import RECORDER_PARAMS
    tree = ast.parse((REPO / "dcdea_ros" / "recorder.py").read_text())
    declared = {}
    for call in (n for n in ast.walk(tree) if isinstance(n, ast.Call)):
        if (getattr(call.func, "attr", None) in ("declare_parameter", "_declare") and len(call.args) >= 2
                and isinstance(call.args[0], ast.Constant)):
            name, default = call.args[0].value, call.args[1]
            if isinstance(default, ast.Name) and default.id == "DEFAULT_CHUNK_INTERVAL_S":
                declared[name] = DEFAULT_CHUNK_INTERVAL_S
            else:
                value = ast.literal_eval(default)
                declared[name] = tuple(v for v in value if v) if isinstance(value, list) else value
    assert declared == {p.name: p.default for p in RECORDER_PARAMS}
    from dcdea_ros.recorder import CHUNK_INTERVAL_RANGE_S
    chunk = next(p for p in RECORDER_PARAMS if p.name == "chunk_interval_s")
    assert (chunk.min, chunk.max) == CHUNK_INTERVAL_RANGE_S


def test_devices_launch_gives_each_device_the_names_of_its_urdf():
    """devices.launch.py (not runnable here: no launch_ros) passes one device_setup to both the
    device's sim_node (its prefixes) and its robot_state_publisher (the URDF with those names)."""
    tree = ast.parse((REPO / "launch" / "devices.launch.py").read_text())
    nodes = {}
    for call in (n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", None) == "Node"):
        kws = {kw.arg: kw.value for kw in call.keywords}
        nodes[kws["executable"].value] = ast.unparse(kws.get("parameters", ast.List(elts=[])))
    assert "device['sim_params']" in nodes["sim_node"], nodes["sim_node"]
    assert "device['robot_description']" in nodes["robot_state_publisher"], nodes["robot_state_publisher"]
    assert any(isinstance(n, ast.Call) and getattr(n.func, "id", None) == "device_setup" for n in ast.walk(tree))
