"""A Foxglove WebSocket client that subscribes to every channel and counts what arrives.

``python -m testbed.live.probe PORT SECONDS``: a stand-in for a Foxglove viewer, so that a
benchmark measures a live run as it costs with someone watching (messages are built and sent
only to subscribed channels). Prints one JSON object: messages and bytes per topic.
"""

from __future__ import annotations

import asyncio
import json
import struct
import sys
import time
from collections import Counter

from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

# foxglove-sdk's name for the Foxglove WebSocket protocol, and the older servers' name.
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
OP_MESSAGE_DATA = 0x01
# Channels are subscribed once no advertisement came for this long: a subscription sent the
# instant a channel is advertised can reach foxglove-sdk's server before it knows the channel.
# The server then answers with a status "Unknown channel ID: <id>", and the channel is
# subscribed again after the same wait.
SETTLE_S = 0.05
UNKNOWN_CHANNEL = "Unknown channel ID: "


async def watch(port: int, seconds: float) -> dict[str, dict[str, int]]:
    """Connect to ``ws://127.0.0.1:port`` (retrying until it is up), subscribe to all, count.

    Returns:
        ``{"messages": {topic: n}, "bytes": {topic: n}}`` over ``seconds`` or until the server
        closes.
    """
    end = time.monotonic() + seconds
    while True:
        try:
            ws = await connect(f"ws://127.0.0.1:{port}", subprotocols=list(SUBPROTOCOLS))  # type: ignore[arg-type]
            break
        except OSError:
            if time.monotonic() > end:
                raise
            await asyncio.sleep(0.05)
    topics: dict[int, str] = {}
    pending: list[int] = []
    settled_at = 0.0  # when the pending channels are subscribed (monotonic seconds)
    n: Counter[str] = Counter()
    size: Counter[str] = Counter()
    async with ws:
        while time.monotonic() < end:
            now = time.monotonic()
            if pending and now >= settled_at:
                subs = [{"id": i, "channelId": i} for i in pending]
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                pending = []
            wait = settled_at - now if pending else end - now
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=max(0.01, wait))
            except TimeoutError:
                if pending:
                    continue
                break
            except ConnectionClosed:
                break
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg.get("op") == "advertise":
                    for ch in msg["channels"]:
                        topics[int(ch["id"])] = ch["topic"]
                        pending.append(int(ch["id"]))
                    settled_at = time.monotonic() + SETTLE_S
                elif msg.get("op") == "status" and UNKNOWN_CHANNEL in msg.get("message", ""):
                    pending.append(int(msg["message"].split(UNKNOWN_CHANNEL)[1]))
                    settled_at = time.monotonic() + SETTLE_S
            elif raw and raw[0] == OP_MESSAGE_DATA:
                topic = topics.get(struct.unpack_from("<I", raw, 1)[0], "?")
                n[topic] += 1
                size[topic] += len(raw) - 13
    return {"messages": dict(n), "bytes": dict(size)}


def main(argv: list[str]) -> int:
    """``PORT SECONDS``: watch and print the counts as JSON."""
    port, seconds = int(argv[0]), float(argv[1])
    sys.stdout.write(json.dumps(asyncio.run(watch(port, seconds))) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
