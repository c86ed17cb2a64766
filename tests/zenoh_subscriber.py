"""A Zenoh subscriber in its own process for the telemetry tests: a loopback peer listening on the
port given, multicast scouting off. Records every sample of ``uav/**`` and the liveliness tokens, until
its standard input is closed, then writes a JSON summary. Prints ``ready`` once subscribed.

Usage: python zenoh_subscriber.py PORT SUMMARY_JSON [SLOW_MS]

With SLOW_MS the callback blocks that long per sample: a deliberately slow consumer.
"""
import json
import sys
import threading
from pathlib import Path

import zenoh

port, summary_path = int(sys.argv[1]), Path(sys.argv[2])
slow_s = float(sys.argv[3]) / 1000.0 if len(sys.argv) > 3 else 0.0
blocker = threading.Event()  # never set: waiting on it is how the slow consumer blocks
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
conf.insert_json5("connect/endpoints", "[]")
conf.insert_json5("scouting/multicast/enabled", "false")
lock = threading.Lock()
samples: dict[str, list] = {}
encodings: dict[str, str] = {}
alive: set[str] = set()


def on_sample(sample):
    if slow_s:
        blocker.wait(slow_s)  # an I/O-bound subscriber: this long per sample
    key = str(sample.key_expr)
    try:
        payload = json.loads(sample.payload.to_bytes())
    except ValueError:
        payload = None
    with lock:
        samples.setdefault(key, []).append(payload)
        encodings[key] = str(sample.encoding)


def on_alive(sample):
    with lock:
        alive.add(str(sample.key_expr))


with zenoh.open(conf) as session:
    sub = session.declare_subscriber("uav/**", on_sample)
    live = session.liveliness().declare_subscriber("uav/**", on_alive, history=True)
    print("ready", flush=True)
    sys.stdin.read()  # until the test closes our stdin
    with lock:
        out = {
            "counts": {k: len(v) for k, v in samples.items()},
            "encodings": encodings,
            "alive": sorted(alive),
            "samples": {k: v[: min(len(v), 5)] + v[-5:] for k, v in samples.items()},
            "observer": samples.get("uav/1/companion/observer", []),
            "truth_t": [s["t_s"] for s in samples.get("uav/1/sitl/truth", []) if s],
        }
    summary_path.write_text(json.dumps(out))
    sub.undeclare()
    live.undeclare()
