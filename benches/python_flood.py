"""The flooding client of `cargo bench --bench daemon_flood -- --python`: puts drag updates
(and, in mode drags+params, `param set`s of air.kd between them) on a particled daemon as fast
as a Python client can, for a number of seconds, then prints how many puts it sent.

Usage: python python_flood.py PORT SIM MODE SECONDS
"""

import json
import sys
import time

import msgpack
import zenoh


def main():
    port, sim, mode, seconds = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    session = zenoh.open(conf)
    block = zenoh.CongestionControl.BLOCK
    force = session.declare_publisher(f"particled/{sim}/cmd/force", congestion_control=block)
    param = session.declare_publisher(f"particled/{sim}/cmd/param", congestion_control=block)
    sets = [
        msgpack.packb({"op": "set", "values": {"air.kd": kd}}) for kd in (1.0, 1.0 + 1e-9)
    ]
    started = time.monotonic()
    i = sent = 0
    while time.monotonic() - started < seconds:
        # A batch between clock reads, as a tight client loop would do.
        for _ in range(100):
            i += 1
            drag = {
                "op": "drag",
                "id": "mouse",
                "particle": 0,
                "target": [0.1 * ((i % 628) / 100.0), 0.0, 0.0],
                "stiffness": 100.0,
                "damping_ratio": 1.0,
            }
            force.put(msgpack.packb(drag))
            sent += 1
            if mode == "drags+params":
                param.put(sets[i % 2])
                sent += 1
    print(sent)
    session.close()


if __name__ == "__main__":
    main()
