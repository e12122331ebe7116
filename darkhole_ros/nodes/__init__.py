"""ROS 2 nodes of the testbed: thin shells over :mod:`darkhole_ros.optics`,
:mod:`darkhole_ros.wfsc` and :mod:`darkhole_ros.rl` (topic contract: ``msg_docs/README.md``)."""
