"""Parameters over ROS (``rcl_interfaces/srv/SetParameters``, parameter files): every change
is applied or refused with the core's reason, read-only ones are refused, a failed
configure can be retried once fixed, unknown keys and empty files stop a node."""

from pathlib import Path

import numpy as np
import pytest
from conftest import PARAMS, change_state, params_args, set_parameter
from lifecycle_msgs.msg import Transition
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt32

from darkhole_ros.nodes.contract import TOPICS, actuator_names, array_to_image, joint_state, reader_qos


def refused(result, name):
    """Whether a SetParameters result refuses the change with a reason naming ``name``."""
    return not result.successful and name in result.reason


@pytest.mark.parametrize("ros", [32], indirect=True)
def test_bench_stroke_limit_is_live_and_invalid_values_are_refused(ros):
    _, client = ros
    bench = client.start("bench_sim", params_args())
    surfaces = []
    client.create_subscription(JointState, "dm/surface", surfaces.append, reader_qos("dm/surface"))
    reset = client.create_publisher(UInt32, "bench/reset", TOPICS["bench/reset"][1])
    correction = client.create_publisher(JointState, "dm/correction", TOPICS["dm/correction"][1])
    client.wait_for(lambda: reset.get_subscription_count() > 0 and correction.get_subscription_count() > 0,
                    30, "bench subscriptions")
    reset.publish(UInt32(data=0))
    client.wait_for(lambda: surfaces, 30, "surface of the reset")
    assert set_parameter(client, "bench_sim", "bench.dm.max_stroke", 5.0e-8).successful
    values = np.zeros(62)
    values[4] = 8.0e-8
    correction.publish(joint_state(client.get_clock().now().to_msg(), [], values))
    client.wait_for(lambda: len(surfaces) > 1, 30, "surface of the command")
    assert surfaces[-1].position[4] == 5.0e-8  # clamped to the new limit
    for name, value in [("bench.precision", "quad"), ("bench.coronagraph.model", "banana"),
                        ("bench.dm.grid_offset_px", [1.0, 0.0, 0.0]), ("bench.dm.max_stroke", -1.0e-8),
                        ("bench.wavelength", float("nan"))]:
        assert refused(set_parameter(client, "bench_sim", name, value), name), name
    # Valid, but the optical model is built at configure: refused while configured.
    assert refused(set_parameter(client, "bench_sim", "bench.precision", "double"), "configure")
    assert refused(set_parameter(client, "bench_sim", "autostart", False), "read-only")
    assert "stroke limit 5e-08 m from the next command" in bench.output()
    for transition in ("DEACTIVATE", "CLEANUP", "CONFIGURE"):  # a new model keeps the new limit
        assert change_state(client, "bench_sim", getattr(Transition, f"TRANSITION_{transition}"))
    assert "configured: 62 actuators, stroke limit 5e-08 m" in bench.output()


@pytest.mark.parametrize("ros", [35], indirect=True)
def test_failed_configure_logs_the_field_and_can_be_retried(ros):
    group, client = ros
    bench = group.start("bench_sim", params_args("autostart:=false", "bench.wavelength:=-5.0e-7",
                                                 "bench.dm.max_stroke:=.nan"))
    assert not change_state(client, "bench_sim", Transition.TRANSITION_CONFIGURE)
    assert "configuration rejected: bench.wavelength: must be a positive" in bench.output()
    # Each field can be fixed on its own while the other is still wrong; bad values stay refused.
    assert refused(set_parameter(client, "bench_sim", "bench.wavelength", -1.0), "bench.wavelength")
    assert set_parameter(client, "bench_sim", "bench.wavelength", 5.0e-7).successful
    assert not change_state(client, "bench_sim", Transition.TRANSITION_CONFIGURE)
    assert "configuration rejected: bench.dm.max_stroke: must be a positive" in bench.output()
    assert set_parameter(client, "bench_sim", "bench.dm.max_stroke", 1.0e-7).successful
    assert change_state(client, "bench_sim", Transition.TRANSITION_CONFIGURE)
    assert "configured: 62 actuators, stroke limit 1e-07 m" in bench.output()


def efc_inputs(client, stamp, field):
    """The four messages of one estimate stamp that efc_controller joins."""
    valid = np.full(field.shape, 255)
    record = joint_state(stamp, ["step", "contrast", *actuator_names(62)], [0, 1e-5, *np.zeros(62)])
    return {"wfsc/estimate": array_to_image(np.stack([field.real, field.imag], axis=-1), stamp, "64FC2"),
            "wfsc/valid": array_to_image(valid, stamp, "mono8"),
            "wfsc/conditioning": array_to_image(np.ones(field.shape), stamp, "64FC1"), "wfsc/step": record}


@pytest.mark.parametrize("ros", [33], indirect=True)
def test_every_node_applies_or_refuses_its_parameters(ros, tmp_path):
    group, client = ros  # no bench: the nodes are only asked through their parameter services
    arguments = {"pwp_estimator": params_args(), "efc_controller": params_args("active:=false"),
                 "rl_policy": params_args(), "episode_recorder": ["-p", f"output:={tmp_path / 'rec'}"]}
    checks = {  # node: [(parameter, value, what the refusal names)]
        "pwp_estimator": [("wfsc.steps", 0, "wfsc.steps"), ("wfsc.pwp.probe_amplitude", 1e-8, "read-only"),
                          ("bench.precision", "double", "read-only")],
        "efc_controller": [("wfsc.efc.gain", 5.0, "wfsc.efc.gain"), ("wfsc.efc.regularisation", "banana",
                                                                     "wfsc.efc.regularisation"),
                           ("bench.dm.max_stroke", 1e-8, "read-only")],
        "rl_policy": [("policy", "other.zip", "read-only"), ("wfsc.efc.gain", 0.5, "read-only")],
        "episode_recorder": [("output", "elsewhere", "read-only")],
    }
    for node, changes in checks.items():  # one node at a time (see LoopClient.start)
        group.start(node, arguments[node])
        for name, value, reason in changes:
            assert refused(set_parameter(client, node, name, value), reason), (node, name)
    assert set_parameter(client, "pwp_estimator", "wfsc.steps", 2).successful
    # wfsc.efc.gain is applied: the same estimate gives half the EFC increment at gain 0.5.
    proposals = []
    client.create_subscription(JointState, "efc/proposal", proposals.append, reader_qos("efc/proposal"))
    publishers = {topic: client.create_publisher(TOPICS[topic][0], topic, TOPICS[topic][1])
                  for topic in ("wfsc/estimate", "wfsc/valid", "wfsc/conditioning", "wfsc/step")}
    client.wait_for(lambda: all(p.get_subscription_count() > 0 for p in publishers.values()), 30,
                    "efc_controller subscriptions")
    field = np.random.default_rng(0).normal(size=(48, 48)) * 1e-3 * (1 + 1j)
    for gain in (1.0, 0.5):
        assert set_parameter(client, "efc_controller", "wfsc.efc.gain", gain).successful
        count = len(proposals)
        for topic, message in efc_inputs(client, client.get_clock().now().to_msg(), field).items():
            publishers[topic].publish(message)
        client.wait_for(lambda count=count: len(proposals) > count, 30, f"proposal at gain {gain}")
    first, second = (np.array(p.position) for p in proposals[-2:])
    assert np.abs(first).max() > 0
    np.testing.assert_allclose(second, 0.5 * first, rtol=1e-12)
    assert group.processes["efc_controller"].alive


@pytest.mark.parametrize("ros", [31], indirect=True)
def test_unknown_keys_and_empty_parameter_files_stop_the_nodes(ros, tmp_path):
    group, client = ros
    misspelt = tmp_path / "bench.yaml"
    text = Path(PARAMS[0]).read_text()
    assert "snr: .inf" in text
    misspelt.write_text(text.replace("snr: .inf", "SNR: 10.0"))
    empty = tmp_path / "empty.yaml"
    empty.write_text("# nothing\n")
    runs = [("bench_sim", [str(misspelt)], "bench.noise.SNR: unknown configuration field"),
            ("pwp_estimator", [str(misspelt), PARAMS[1]], "bench.noise.SNR: unknown configuration field"),
            ("bench_sim", [str(empty)], f"{empty}: empty parameter file")]
    for node, files, line in runs:
        process = group.start(node, [a for path in files for a in ("--params-file", path)])
        assert process.popen.wait(timeout=60) == 1, process.output()
        assert line in process.output()


def describe(client, node, name):
    """``rcl_interfaces/srv/DescribeParameters``: the descriptor of ``name``."""
    from conftest import call_service
    from rcl_interfaces.srv import DescribeParameters

    return call_service(client, DescribeParameters, f"{node}/describe_parameters",
                        DescribeParameters.Request(names=[name]), f"descriptor of {name}").descriptors[0]


@pytest.mark.parametrize("ros", [4], indirect=True)
def test_stroke_limit_is_a_float_in_its_documented_range(ros):
    group, client = ros
    client.start("bench_sim", params_args())
    limits = describe(client, "bench_sim", "bench.dm.max_stroke").floating_point_range
    assert [(r.from_value, r.to_value) for r in limits] == [(0.0, 1.0e-5)]
    text = set_parameter(client, "bench_sim", "bench.dm.max_stroke", "5e-8")  # ros2 param set ... 5e-8
    assert refused(text, "bench.dm.max_stroke") and "write 5.0e-8" in text.reason, text.reason
    integer = set_parameter(client, "bench_sim", "bench.dm.max_stroke", 1)
    assert refused(integer, "bench.dm.max_stroke") and "1 m" in integer.reason, integer.reason
    for value in (1.0, 2.0e-5, 0.0 - 1.0e-12):
        assert refused(set_parameter(client, "bench_sim", "bench.dm.max_stroke", value), "max_stroke")
    assert set_parameter(client, "bench_sim", "bench.dm.max_stroke", 1.0e-5).successful
    # an integer in a parameter file stops the node instead of lifting the clamp to 1 m
    process = group.start("pwp_estimator", params_args("bench.dm.max_stroke:=1"))
    assert process.popen.wait(timeout=60) == 1, process.output()
    assert "bench.dm.max_stroke: must be a float" in process.output()


@pytest.mark.parametrize("ros", [5], indirect=True)
def test_dead_actuators_is_an_integer_array_that_may_be_empty(ros, tmp_path):
    from conftest import call_service
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParameters

    group, client = ros
    empty = tmp_path / "empty_list.yaml"  # rcl cannot type an empty list
    empty.write_text("/**:\n  ros__parameters:\n    bench:\n      truth:\n        dead_actuators: []\n")
    bench = group.start("bench_sim", [*params_args("autostart:=false"), "--params-file", str(empty)])
    name = "bench.truth.dead_actuators"

    def value():
        return call_service(client, GetParameters, "bench_sim/get_parameters",
                            GetParameters.Request(names=[name]), f"value of {name}").values[0]

    assert describe(client, "bench_sim", name).type == ParameterType.PARAMETER_INTEGER_ARRAY
    assert value().type == ParameterType.PARAMETER_INTEGER_ARRAY and list(value().integer_array_value) == []
    assert set_parameter(client, "bench_sim", name, [3, 5]).successful
    assert list(value().integer_array_value) == [3, 5]
    # ``ros2 param set /bench_sim bench.truth.dead_actuators "[]"`` sends an empty bool array
    untyped = ParameterMsg(name=name, value=ParameterValue(type=ParameterType.PARAMETER_BOOL_ARRAY))
    result = call_service(client, SetParameters, "bench_sim/set_parameters",
                          SetParameters.Request(parameters=[untyped]), f"{name} := []").results[0]
    assert result.successful, result.reason
    assert value().type == ParameterType.PARAMETER_INTEGER_ARRAY and list(value().integer_array_value) == []
    assert refused(set_parameter(client, "bench_sim", name, [1.5]), "")
    assert set_parameter(client, "bench_sim", name, [7]).successful
    assert change_state(client, "bench_sim", Transition.TRANSITION_CONFIGURE)
    assert "configured: 62 actuators" in bench.output()


def test_each_parameter_s_meaning_is_written_once_in_its_shipped_file():
    from darkhole_ros.config_schema import parameter_comments
    from darkhole_ros.nodes.params import section_names

    for path in PARAMS:
        comments = parameter_comments(Path(path))
        section = next(iter(comments)).split(".")[0]
        assert sorted(comments) == sorted(section_names(section)), path  # every field, nothing else
        assert all(comments.values()), [name for name, text in comments.items() if not text]
    bench, wfsc = (parameter_comments(Path(path)) for path in PARAMS)
    assert bench["bench.dm.max_stroke"] == "[m] OPD limit per actuator, clamped by the DM driver"  # its line
    assert wfsc["wfsc.efc.schedule"].startswith("log10(alpha^2 / s_max^2) per step")  # the line above it
    assert bench["bench.aberration.basis"].endswith("| active, only the 62 controlled ones (no floor)")
    assert bench["bench.truth.dead_actuators"].startswith("active-actuator indices")  # left out, commented


@pytest.mark.parametrize("ros", [42], indirect=True)
def test_every_declared_parameter_is_described_by_its_comment_in_the_shipped_file(ros, tmp_path):
    from conftest import call_service
    from rcl_interfaces.srv import DescribeParameters, ListParameters

    from darkhole_ros.config_schema import parameter_comments
    from darkhole_ros.optics import Bench, BenchConfig
    from darkhole_ros.wfsc import PairwiseProbing, WfscConfig, synthetic_model
    from darkhole_ros.wfsc.iefc import CALIBRATION_SEED, calibrate_in_dark_hole

    group, client = ros
    written = {**parameter_comments(Path(PARAMS[0])), **parameter_comments(Path(PARAMS[1]))}
    wfsc = WfscConfig()
    probes = PairwiseProbing(synthetic_model(BenchConfig()), wfsc.pwp).probe_commands
    calibrate_in_dark_hole(Bench(BenchConfig()), probes, wfsc.iefc, CALIBRATION_SEED).save(tmp_path / "c.npz")
    arguments = {"bench_sim": params_args("autostart:=false"), "pwp_estimator": params_args(),
                 "efc_controller": params_args(), "rl_policy": params_args(),
                 "iefc_controller": params_args(f"calibration:={tmp_path / 'c.npz'}"),
                 "episode_recorder": ["-p", f"output:={tmp_path / 'rec'}"],
                 "dashboard": params_args("port:=0")}
    rclpy_own = {"use_sim_time", "start_type_description_service"}  # declared by rclpy, not by the nodes
    described = set()
    for node, ros_args in arguments.items():  # every module that declares parameters, one node at a time
        group.start(node, ros_args)
        names = call_service(client, ListParameters, f"{node}/list_parameters", ListParameters.Request(),
                             f"parameters of {node}").result.names
        request = DescribeParameters.Request(names=names)
        descriptors = call_service(client, DescribeParameters, f"{node}/describe_parameters", request,
                                   f"descriptors of {node}").descriptors
        for descriptor in descriptors:
            if descriptor.name in rclpy_own:
                continue
            assert descriptor.description, (node, descriptor.name)
            if descriptor.name.split(".")[0] in ("bench", "wfsc"):
                assert descriptor.description == written[descriptor.name], (node, descriptor.name)
                described.add(descriptor.name)
    assert described == set(written)  # every parameter of both files is declared by some node
