"""The live view of the loop and the replay of a recorded run, as one web page (no ROS import).

:mod:`.frames` encodes what the page is sent, :mod:`.live` keeps the live state that the
``dashboard`` node feeds (``darkhole_ros.nodes.dashboard``), :mod:`.replay` reads a run's
bags (``darkhole-dashboard --bag RUN``), :mod:`.server` serves the page (``static/``) and
its WebSocket on 127.0.0.1, and :mod:`.browser` opens it in headless Chromium (the tests,
the benchmark). The submodules are imported where used, so that a command needing only
:func:`.server.check_port` does not load the bag reader.
"""
