"""``msg_docs/README.md`` says what the code does: the QoS of every topic, the ``~/ready`` reply."""

from conftest import ROOT, domain
from rclpy.qos import DurabilityPolicy, HistoryPolicy

from darkhole_ros.nodes.contract import TOPICS

DOCS = (ROOT / "msg_docs" / "README.md").read_text()


def table_rows():
    """``{first cell: [cells]}`` of every Markdown table row of msg_docs."""
    rows = {}
    for line in DOCS.splitlines():
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
        if line.startswith("|") and len(cells) > 3:
            rows[cells[0].strip("`")] = cells
    return rows


def test_every_topic_is_documented_with_its_qos():
    rows = table_rows()
    for topic, (message_type, qos, publishers) in TOPICS.items():
        _, documented_type, _, documented_qos, documented_publishers, *_ = rows[topic]
        for node in publishers:  # the code's publishers are the documented ones
            assert node in documented_publishers, (topic, node, documented_publishers)
        assert documented_type.endswith(message_type.__name__), topic
        latched = qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
        assert ("latched" in documented_qos) == latched, (topic, documented_qos)
        if qos.history == HistoryPolicy.KEEP_ALL and documented_qos not in ("command",):
            assert "keep all" in documented_qos, (topic, documented_qos)


def test_ready_reply_is_documented_as_the_nodes_send_it():
    # A node's real ~/ready reply, with 2 publishers matched to its subscription and 3
    # subscribers to its publisher, written with the documented placeholders, is the
    # documented reply.
    import json
    import time

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_srvs.srv import Trigger

    from darkhole_ros.environment import prepare_dds
    from darkhole_ros.nodes.runtime import add_ready_service

    purpose = table_rows()["<node>/ready"][3]
    prepare_dds(keep_users=False)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain(28))
    executor = SingleThreadedExecutor(context=context)
    try:
        node, peer = (rclpy.create_node(name, context=context) for name in ("ready_node", "ready_peer"))
        reset_type, reset_qos, _ = TOPICS["bench/reset"]
        step_type, step_qos, _ = TOPICS["wfsc/step"]
        node.create_subscription(reset_type, "bench/reset", lambda message: None, reset_qos)
        node.create_publisher(step_type, "wfsc/step", step_qos)
        for _ in range(2):
            peer.create_publisher(reset_type, "bench/reset", reset_qos)
        for _ in range(3):
            peer.create_subscription(step_type, "wfsc/step", lambda message: None, step_qos)
        add_ready_service(node)
        client = peer.create_client(Trigger, "ready_node/ready")
        for ros_node in (node, peer):
            executor.add_node(ros_node)
        expected = {"inputs": {"bench/reset": 2}, "outputs": {"wfsc/step": 3}}

        def ours(reply):  # the test's topics of a reply (a node also has e.g. parameter_events)
            return {key: {topic: reply[key].get(topic) for topic in expected.get(key, {})} for key in reply}

        reply, deadline = {}, time.monotonic() + 30
        while ours(reply) != expected and time.monotonic() < deadline:
            if client.service_is_ready():
                future = client.call_async(Trigger.Request())
                executor.spin_until_future_complete(future, timeout_sec=2)
                reply = json.loads(future.result().message) if future.done() else {}
            executor.spin_once(timeout_sec=0.05)
        assert ours(reply) == expected, reply
        written = (json.dumps(ours(reply)).replace('"bench/reset": 2', "topic: matched publishers")
                   .replace('"wfsc/step": 3', "topic: matched subscribers"))
        assert f"`{written}`" in purpose, purpose
    finally:
        executor.shutdown()
        rclpy.shutdown(context=context)


def test_every_roster_node_runs_is_documented_and_every_bench_drives_dm_and_camera():
    import importlib

    from darkhole_ros import roster

    for node in roster.NODES:
        assert callable(importlib.import_module(node.target).main), node.name
        assert node.ready in TOPICS and set(node.publishes) <= TOPICS.keys(), node.name
        assert f"`{node.name}`" in DOCS, node.name
    for bench, nodes in roster.BENCHES.items():  # together, what msg_docs asks of a DM + camera driver
        published = [topic for name in nodes for topic in roster.entry(name).publishes]
        assert sorted(published) == ["bench/episode", "camera/image", "dm/saturation", "dm/surface"], bench
        assert [roster.entry(name).role for name in nodes] == ["bench"] * len(nodes), bench
