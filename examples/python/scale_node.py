"""A segflow node in Python: multiplies every sample by `factor` (the twin of `example.scale`).

    [nodes.scaled]
    kind = "external"
    command = ["python3", "examples/python/scale_node.py"]
    inputs = ["source.out"]
    outputs = { out = "samples" }
    params = { factor = 2.0, unit_suffix = "" }
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import segflow_node  # noqa: E402
import segflow_wire as wire  # noqa: E402


def process(node: segflow_node.Node, _input: int, msg: wire.Message) -> None:
    body = msg.body
    if isinstance(body, wire.Samples):
        factor = float(node.params["factor"])
        suffix = node.params.get("unit_suffix", "")
        body.values = [v * factor for v in body.values]
        body.channels = [(name, unit + suffix) for name, unit in body.channels]
    node.send("out", body, stream=msg.stream)


if __name__ == "__main__":
    segflow_node.run(process=process)
