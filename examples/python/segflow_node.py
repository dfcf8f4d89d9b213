"""Write a segflow node in Python: the contract of ``kind = "external"``, done once.

The runtime starts the program with one JSON line on stdin (the handoff, see
framework/src/external.rs and the README). This module reads it, opens the Zenoh session it
describes, subscribes to the inputs, waits until the consumers of every output listen,
declares the node alive, and then calls your code:

    import segflow_node

    def process(node, input_index, message):   # every data message, in arrival order
        node.send("out", message.body, stream=message.stream)

    segflow_node.run(process=process)           # or run(produce=...) for a source

End-of-stream on every output is sent for you once all inputs have ended (or ``produce``
returns False, or SIGTERM arrives); the program then stays until its consumers have finished
and exits 0. Requires ``eclipse-zenoh`` of the same version as segflow's Zenoh (1.10).
"""

from __future__ import annotations

import json
import queue
import signal
import sys
import threading
import time
from typing import Callable, Dict, List, Optional

import zenoh

import segflow_wire as wire

HANDOFF_VERSION = 2


class Node:
    """The running node: its parameters, and ``send`` for its outputs."""

    def __init__(self, handoff: dict, session: zenoh.Session):
        self.handoff = handoff
        self.id: str = handoff["node"]
        self.params: dict = handoff["params"]
        self.session = session
        self._outputs: Dict[str, dict] = {o["port"]: o for o in handoff["outputs"]}
        self._publishers = {
            port: session.declare_publisher(o["key"], congestion_control=zenoh.CongestionControl.BLOCK)
            for port, o in self._outputs.items()
        }
        self._seq = {port: 0 for port in self._outputs}
        # Consumers accept a message only from the session that holds this node's token, which
        # they tell by the message's source.
        self._source_sn = {port: 0 for port in self._outputs}
        self.stopping = threading.Event()

    def send(self, port: str, body: wire.Body, stream: Optional[str] = None) -> None:
        """Sends one message on output ``port`` (its sequence number is stamped here)."""
        if port not in self._publishers:
            raise KeyError(f"node `{self.id}` has no output `{port}` (it has: {', '.join(self._outputs) or 'none'})")
        msg = wire.Message(stream if stream is not None else self.id, self._seq[port], body)
        self._seq[port] += 1
        publisher = self._publishers[port]
        source = zenoh.SourceInfo(publisher.id, self._source_sn[port])
        self._source_sn[port] = (self._source_sn[port] + 1) % 2**32
        publisher.put(wire.encode(msg), source_info=source)

    def _wait_matched(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        for port, out in self._outputs.items():
            if not out["consumers"]:
                continue
            while not self._publishers[port].matching_status.matching:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"node `{self.id}`: nobody subscribed to output `{port}` ({out['key']}) within {timeout:.0f} s")
                time.sleep(0.005)

    def _end(self, timeout: float) -> None:
        for port in self._outputs:
            self.send(port, wire.EndOfStream(), stream="")
        consumers = {key for o in self._outputs.values() for key in o["consumers"]}
        alive = set()
        lock = threading.Lock()

        def seen(sample: zenoh.Sample) -> None:
            with lock:
                key = str(sample.key_expr)
                if sample.kind == zenoh.SampleKind.PUT:
                    alive.add(key)
                else:
                    alive.discard(key)

        watchers = [self.session.liveliness().declare_subscriber(k, seen, history=True) for k in consumers]
        # A liveliness change can overtake data: stay until the consumers are done with ours.
        deadline = time.monotonic() + timeout
        time.sleep(0.05)
        while time.monotonic() < deadline:
            with lock:
                if not alive:
                    break
            time.sleep(0.01)
        for w in watchers:
            w.undeclare()


def run(process: Optional[Callable[[Node, int, wire.Message], None]] = None,
        produce: Optional[Callable[[Node], bool]] = None,
        finish: Optional[Callable[[Node], None]] = None) -> None:
    """Runs the node described by the handoff on stdin until it has finished."""
    handoff = json.loads(sys.stdin.readline())
    if handoff.get("version") != HANDOFF_VERSION:
        sys.exit(f"segflow_node: handoff version {handoff.get('version')} is not {HANDOFF_VERSION}")
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(handoff["zenoh"])))
    node = Node(handoff, session)
    signal.signal(signal.SIGTERM, lambda *_: node.stopping.set())
    inbox: "queue.Queue[tuple[int, Optional[bytes]]]" = queue.Queue()
    inputs: List[dict] = handoff["inputs"]
    subscribers = [
        session.declare_subscriber(i["key"], lambda s, n=n: inbox.put((n, s.payload.to_bytes())))
        for n, i in enumerate(inputs)
    ]

    # A producer that vanishes ends its input (None in the inbox); on a restart, so does one
    # that is already gone.
    def producer_seen(n: int, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            inbox.put((n, None))

    subscribers += [
        session.liveliness().declare_subscriber(i["producer_alive"], lambda s, n=n: producer_seen(n, s))
        for n, i in enumerate(inputs)
    ]
    if handoff["restart"] > 0:
        for n, i in enumerate(inputs):
            if not list(session.liveliness().get(i["producer_alive"], timeout=1.0)):
                inbox.put((n, None))
    node._wait_matched(handoff["wait_timeout_s"])
    token = session.liveliness().declare_token(f"{handoff['alive']}/{session.zid()}")
    try:
        if inputs:
            if process is None:
                sys.exit(f"segflow_node: node `{node.id}` has inputs but no process function")
            ended = [False] * len(inputs)
            while not all(ended) and not node.stopping.is_set():
                try:
                    n, payload = inbox.get(timeout=0.1)
                except queue.Empty:
                    continue
                if payload is None:
                    ended[n] = True
                    continue
                msg = wire.decode(payload)
                if isinstance(msg.body, wire.EndOfStream):
                    ended[n] = True
                elif not ended[n]:
                    process(node, n, msg)
        elif produce is not None:
            while not node.stopping.is_set() and produce(node):
                pass
        if finish is not None:
            finish(node)
        node._end(handoff["wait_timeout_s"])
    finally:
        for s in subscribers:
            s.undeclare()
        token.undeclare()
        session.close()
