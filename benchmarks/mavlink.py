"""A MAVLink vehicle on loopback: the COMMAND_ACK round trip and the telemetry's bytes per second.

Measured in one run: ``hrlctf vehicle`` in a process of its own (blue's first UAV of the scouts game, signed, in
real time at rtf 1) and a signed ground station (``MavlinkLink``) here. ``--commands`` times DO_CHANGE_SPEED,
one every 0.05-0.15 s (at random, so at random phases of the vehicle's loop): the round trip from the send to its
COMMAND_ACK (p50, p95, p99 ms; target p50 <= 10 ms). Then ``--seconds`` of telemetry at the default rates, counted
at the ground station: MAVLink bytes per second, and with the 28 bytes of IPv4 and UDP headers per datagram,
against a 64 kbit/s telemetry radio.

Prints the figures and the ratios to the targets, writes JSON (default ``benchmarks/results/mavlink.json``).
Run: ``python benchmarks/mavlink.py``.
"""

from __future__ import annotations

import argparse
import os
import random
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from _common import machine_info, write_report  # noqa: E402
from hrlctf.nodes.mavlink_link import MavlinkLink, load_key, make_key_file  # noqa: E402

RADIO_BPS = 64_000 / 8  # a 64 kbit/s telemetry radio, bytes per second
UDP_IP = 28  # IPv4 + UDP header bytes per datagram


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--commands", type=int, default=200)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--out", default="benchmarks/results/mavlink.json")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    key_file = tmp / "bench.key"
    make_key_file(key_file)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a free port
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "hrlctf.cli", "vehicle", "--key", str(key_file), "--port",
                             str(port)], stderr=subprocess.DEVNULL)
    gcs = MavlinkLink(key=load_key(key_file), system=255, component=190, link_id=1, peer=("127.0.0.1", port))
    e = gcs.encoder()
    rtts: list[float] = []
    lost = 0
    rng = random.Random(0)
    try:
        t0 = time.perf_counter()
        while not any(m.get_type() == "HEARTBEAT" for m, _ in gcs.receive()):
            if time.perf_counter() - t0 > 120:
                raise SystemExit("the vehicle did not answer within 120 s")
            gcs.send(e.heartbeat_encode(6, 8, 0, 0, 0))  # a ground station's heartbeat: it answers this address
            time.sleep(0.2)
        for k in range(args.commands):
            gcs.send(e.command_long_encode(1, 1, 178, 0, 0, 2.0 + (k % 2), -1, 0, 0, 0, 0))  # DO_CHANGE_SPEED
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < 1.0:
                got = [m for m, _ in gcs.receive() if m.get_type() == "COMMAND_ACK"]
                if got:
                    rtts.append((time.perf_counter() - t0) * 1e3)
                    break
                time.sleep(0.0002)
            else:
                lost += 1
            time.sleep(rng.uniform(0.05, 0.15))  # at random phases of the vehicle's 100 Hz loop, not locked to it
        gcs.receive()
        nbytes = frames = 0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < args.seconds:
            for m, _ in gcs.receive():
                nbytes += len(m.get_msgbuf())
                frames += 1
            time.sleep(0.002)
        wall = time.perf_counter() - t0
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        gcs.close()
    p50, p95, p99 = (float(np.percentile(rtts, q)) for q in (50, 95, 99))
    bps, bps_ip = nbytes / wall, (nbytes + frames * UDP_IP) / wall
    print(f"COMMAND_ACK round trip over {len(rtts)} commands ({lost} unanswered): p50 {p50:.2f} ms, p95 {p95:.2f}, "
          f"p99 {p99:.2f} (target p50 <= 10 ms: ratio {p50 / 10:.2f})")
    print(f"telemetry: {frames / wall:.1f} frames/s, {bps:.0f} B/s of MAVLink, {bps_ip:.0f} B/s with UDP/IP "
          f"headers = {bps_ip / RADIO_BPS:.2f} of a 64 kbit/s radio")
    write_report({"machine": machine_info(), "commands": len(rtts), "unanswered": lost,
                  "rtt_ms": {"p50": p50, "p95": p95, "p99": p99}, "target_p50_ms": 10.0,
                  "telemetry": {"seconds": wall, "frames_per_s": frames / wall, "bytes_per_s": bps,
                                "bytes_per_s_with_udp_ip": bps_ip, "radio_64kbit_share": bps_ip / RADIO_BPS}},
                 args.out)


if __name__ == "__main__":
    main()
