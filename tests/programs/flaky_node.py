"""Test program: passes samples through, but on its first start exits with status 3 after
`fail_after` messages (it leaves `marker` behind so that a restart behaves)."""

import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "../../examples/python"))

import segflow_node  # noqa: E402

seen = 0


def process(node, _input, msg):
    global seen
    marker = node.params["marker"]
    if not os.path.exists(marker) and seen >= node.params["fail_after"]:
        open(marker, "w").close()
        os._exit(3)
    seen += 1
    node.send("out", msg.body, stream=msg.stream)


segflow_node.run(process=process)
