"""``msg_docs/README.md`` says what the code does: the QoS of every topic, the ``~/ready`` reply."""

from conftest import ROOT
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
    purpose = table_rows()["<node>/ready"][3]
    reply = '{"inputs": {topic: matched publishers}, "outputs": {topic: matched subscribers}}'
    assert f"`{reply}`" in purpose, purpose
