"""``hrlctf vehicle``: one simulated quadrotor as an ArduCopter-like MAVLink 2 vehicle, in real time, for a ground
station (MAVProxy, QGroundControl, MAVSDK, a pymavlink script) to fly; signed unless ``--unsigned``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from . import options as opt

__all__ = ["add_vehicle"]

Subparsers = Any


def add_vehicle(sub: Subparsers) -> None:
    """``hrlctf vehicle``."""
    p = sub.add_parser(
        "vehicle", help="fly a simulated UAV over MAVLink 2 (an ArduCopter-like vehicle on UDP, signed)",
        description="Put blue's first UAV of a game on a MAVLink 2 UDP port as an ArduCopter-like vehicle (GUIDED, "
                    "LAND, RTL, LOITER, STABILIZE; arm, take off, go to; telemetry) and run its world in real time "
                    "until Ctrl-C or --seconds. It answers whoever sent it the last good frame. Command links are "
                    "signed: --key names a key file (mode 0600, one line: the passphrase; the key is its SHA-256, "
                    "as MAVProxy's 'signing setup <passphrase>' makes it); --unsigned takes any frame. See "
                    "docs/mavlink.md.",
        epilog="example: hrlctf vehicle --key blue.key --make-key --port 14550, then: mavproxy.py --master=udpout:"
               "127.0.0.1:14550 and 'signing setup <passphrase>' in MAVProxy",
    )
    p.add_argument("--port", type=opt.int_range(0, 65535), default=14550, help="UDP port (default: 14550)")
    p.add_argument("--bind", default="127.0.0.1", help="address to bind (default: 127.0.0.1, loopback only)")
    key = p.add_mutually_exclusive_group(required=True)
    key.add_argument("--key", metavar="FILE", help="the signing key file (mode 0600; its one line: the passphrase)")
    key.add_argument("--unsigned", action="store_true", help="take unsigned frames (anyone on the port commands it)")
    p.add_argument("--make-key", action="store_true",
                   help="make the --key file (a random passphrase, mode 0600) when it does not exist")
    p.add_argument("--game", default="scouts", help="the game preset whose map and UAVs it flies (default: scouts)")
    p.add_argument("--seed", type=opt.seed, default=0, help="the map's seed (default: 0)")
    p.add_argument("--system", type=opt.int_range(1, 255), default=1, help="its MAVLink system id (default: 1)")
    p.add_argument("--rtf", type=opt.number_range(0.1, 10.0), default=1.0, help="real-time factor (default: 1)")
    p.add_argument("--seconds", type=opt.number_range(0.0, 86400.0, lo_open=True), default=None,
                   help="stop after this many simulated seconds (default: run until Ctrl-C)")
    p.set_defaults(func=cmd_vehicle)


def cmd_vehicle(args: argparse.Namespace) -> int:
    """Run the vehicle (see :func:`add_vehicle`)."""
    from ..game.config import preset
    from ..nodes.mavlink_link import MavlinkLink, load_key, make_key_file
    from ..sim3d.mavlink_vehicle import run_realtime, vehicle_on_field

    game = preset(args.game)
    if game.blue.n_air == 0:
        raise ValueError(f"--game {args.game} has no blue UAV; pick a game with one (e.g. scouts)")
    if args.make_key and not args.unsigned and not Path(args.key).exists():
        make_key_file(args.key)
        print(f"made the signing key file {args.key} (mode 0600); its one line is the passphrase a ground station "
              "needs (MAVProxy: signing setup <passphrase>)", file=sys.stderr)
    key = None if args.unsigned else load_key(args.key)
    link = MavlinkLink((args.bind, args.port), key=key, system=args.system)
    try:
        vehicle = vehicle_on_field(game, args.seed, link, args.system)
        host, port = link.address
        print(f"MAVLink vehicle {vehicle.copter.name} (system {args.system}, ArduCopter-like) on udp {host}:{port}, "
              f"{'signed' if key else 'UNSIGNED: anyone who reaches the port commands it'}; the {args.game} field "
              f"at rtf {args.rtf:g}. Connect: mavproxy.py --master=udpout:{host}:{port}", file=sys.stderr,
              flush=True)
        try:
            run_realtime(vehicle, args.rtf, args.seconds)
        except KeyboardInterrupt:
            pass
    finally:
        link.close()
    world = vehicle.copter.w
    c = link.counts
    print(f"{world.time:.1f} s simulated; frames accepted {c['accepted']}, unsigned {c['unsigned']}, bad signature "
          f"{c['bad_signature']}, replayed {c['replayed']}, bad {c['bad_frame']}; commands answered "
          f"{len(vehicle.commands)}", file=sys.stderr)
    return 0
