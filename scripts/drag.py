#!/usr/bin/env python3
"""Apply, move or clear a dragging force on a running particled simulation.

Usage (with a Python that has the particled_client package: .venv/bin/python, made by
scripts/test, or any environment where `pip install clients/python` ran):
    # a constant dragging force of [0, 10, 0] N on particle 0 (stays until cleared)
    python scripts/drag.py --force 0,10,0 --particles 0
    # a mouse spring pulling particle 0 toward (0, 0.5, 0), k = 200 1/s^2 per unit mass
    python scripts/drag.py --target 0,0.5,0 --stiffness 200
    # the same, held only while this script runs (released on Ctrl-C or if it dies)
    python scripts/drag.py --target 0,0.5,0 --stiffness 200 --client me
    # move the spring's target around a circle of radius 0.2 for 10 s at 30 Hz
    python scripts/drag.py --move --target 0,0,0 --radius 0.2 --period 2 --seconds 10
    # remove it (by id; --all removes every client force)
    python scripts/drag.py --clear --id drag
"""

import argparse
import math
import sys
import threading
import time

try:
    import particled_client as pc
except ImportError as e:  # a Python without the package
    sys.exit(f"error: {e}: this script needs the particled_client package; run it with "
             ".venv/bin/python (scripts/test makes .venv) or pip install clients/python")

EPILOG = """\
Forces (ForceCmd on <prefix>/<sim>/cmd/force):
  --force FX,FY,FZ --particles I,J   op "set": a constant force in N added to each listed
                                     particle every step (the course notes' dragging force)
  --target X,Y,Z --stiffness K       op "drag": a mouse spring evaluated by the daemon every
                                     step, f = -m (K (x - target) + 2 zeta sqrt(K) v), K per
                                     unit mass in 1/s^2, zeta = --damping-ratio (1: critical)
  Sending again with the same --id replaces the force (moves the spring's target).

Lifetime:
  Without --client the force is fire-and-forget: it stays in the simulation after this
  script exits, until cleared (--clear --id ID) or replaced.
  With --client NAME the force is tagged with NAME and the script declares the Zenoh
  liveliness token <prefix>/<sim>/clients/NAME, then keeps running until Ctrl-C (or
  --seconds). On exit it clears the force; and if the script dies or loses its connection,
  the token disappears and the daemon releases every force tagged NAME by itself (a
  `released` event on <prefix>/<sim>/events). Use a NAME no other client uses.

Move mode (--move):
  Sends the spring again and again with a moving target, --rate times per second for
  --seconds (default 5; 0 = until Ctrl-C), along --path:
    circle  centre --target, radius --radius, in the plane --plane (default xy), one turn
            per --period seconds
    line    back and forth between --target and --to, one round trip per --period seconds
  The first update is acknowledged (errors are reported), later ones are sent with put.
  At the end the spring is cleared unless --keep is given. With --client the token is held
  while moving (and --keep cannot keep it: the daemon releases it when the token goes).

Exit status (the particled CLI's): 0 ok (also at the Ctrl-C that ends a --client hold
without --seconds, or a --move --seconds 0), 1 no daemon answered or another failure, 2 bad
arguments or an error reply from the daemon, 130 Ctrl-C (SIGINT) before the seconds of a
hold or a move were up (the force is cleared first).
"""


def parse_args():
    p = argparse.ArgumentParser(
        description="Apply, move or clear a dragging force on a particled simulation: a "
        "constant force or a mouse spring.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EPILOG,
    )
    pc.add_connection_args(p)
    f = p.add_argument_group("force")
    f.add_argument("--id", default="drag", help="force id (default drag)")
    f.add_argument("--force", type=pc.vec3, metavar="FX,FY,FZ",
                   help="constant force in N (op set) on --particles")
    f.add_argument("--particles", type=pc.int_list, default=[0], metavar="I,J,...",
                   help="particles the constant force acts on (default 0)")
    f.add_argument("--target", type=pc.vec3, metavar="X,Y,Z",
                   help="mouse-spring target in m (op drag); with --move the path's centre "
                   "or start")
    f.add_argument("--particle", type=int, default=0,
                   help="particle the mouse spring holds (default 0)")
    f.add_argument("--stiffness", type=pc.positive_float, default=100.0, metavar="K",
                   help="mouse-spring stiffness per unit mass in 1/s^2 (default 100)")
    f.add_argument("--damping-ratio", type=float, default=1.0, metavar="ZETA",
                   help="mouse-spring damping ratio (default 1, critical)")
    f.add_argument("--ttl-ms", type=int, default=None, metavar="MS",
                   help="a deadman: the daemon releases the mouse spring MS milliseconds "
                   "after the last drag of its id unless another renews it (--move renews "
                   "it at every point; default: none)")
    f.add_argument("--client", metavar="NAME",
                   help="tag the force with NAME, hold the liveliness token "
                   "<prefix>/<sim>/clients/NAME and keep running until Ctrl-C; the force "
                   "is released when the script exits (see below)")
    f.add_argument("--clear", action="store_true", help="remove the force --id")
    f.add_argument("--all", action="store_true",
                   help="with --clear: remove every client force")
    m = p.add_argument_group("move mode")
    m.add_argument("--move", action="store_true",
                   help="move the mouse spring's target along --path")
    m.add_argument("--path", choices=["circle", "line"], default="circle",
                   help="path of the target (default circle)")
    m.add_argument("--radius", type=pc.positive_float, default=0.2,
                   help="circle radius in m (default 0.2)")
    m.add_argument("--plane", choices=["xy", "xz", "yz"], default="xy",
                   help="plane of the circle (default xy)")
    m.add_argument("--to", type=pc.vec3, metavar="X,Y,Z",
                   help="other end of the line path")
    m.add_argument("--period", type=pc.positive_float, default=2.0,
                   help="seconds per turn or round trip (default 2)")
    m.add_argument("--rate", type=pc.positive_float, default=30.0,
                   help="target updates per second (default 30)")
    m.add_argument("--seconds", type=float, default=None,
                   help="how long to move (default 5; 0 = until Ctrl-C), or with --client "
                   "how long to hold the force (default until Ctrl-C)")
    m.add_argument("--keep", action="store_true",
                   help="after --move, leave the spring at its last target")
    args = p.parse_args()
    modes = sum([args.force is not None, args.target is not None and not args.move,
                 args.clear, args.move])
    if modes != 1:
        p.error("give exactly one of --force, --target (spring), --move, --clear")
    if args.move:
        if args.target is None:
            args.target = [0.0, 0.0, 0.0]
        if args.path == "line" and args.to is None:
            p.error("--path line needs --to X,Y,Z")
    if args.all and not args.clear:
        p.error("--all goes with --clear")
    if args.seconds is not None and args.seconds < 0:
        p.error("--seconds must be >= 0")
    if not (args.damping_ratio >= 0 and math.isfinite(args.damping_ratio)):
        p.error("--damping-ratio must be >= 0")
    if args.ttl_ms is not None and not 1 <= args.ttl_ms <= 3_600_000:
        p.error("--ttl-ms must be 1 to 3600000")
    return args


def spring(args, target):
    cmd = {"op": "drag", "id": args.id, "particle": args.particle,
           "target": [float(c) for c in target], "stiffness": args.stiffness,
           "damping_ratio": args.damping_ratio}
    if args.ttl_ms is not None:
        cmd["ttl_ms"] = args.ttl_ms
    if args.client:
        cmd["client"] = args.client
    return cmd


def path_point(args, s):
    """The target at time s (seconds since the start of the move)."""
    phase = 2.0 * math.pi * s / args.period
    c = list(args.target)
    if args.path == "circle":
        i, j = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}[args.plane]
        c[i] += args.radius * math.cos(phase)
        c[j] += args.radius * math.sin(phase)
        return c
    u = 0.5 * (1.0 - math.cos(phase))  # 0 -> 1 -> 0 per period
    return [a + u * (b - a) for a, b in zip(args.target, args.to)]


def hold(seconds):
    """Waits for Ctrl-C (or `seconds`); True if interrupted."""
    stop = threading.Event()
    try:
        if seconds:
            stop.wait(seconds)
        else:
            while True:
                stop.wait(3600)
    except KeyboardInterrupt:
        return True
    return False


def describe(reply):
    return f"{reply.get('kind', '?')} at tick {reply.get('tick')} (t = {reply.get('t', 0):.4f} s)"


def main():
    args = parse_args()

    def run():
        with pc.connect(args) as c:
            if args.clear:
                cmd = {"op": "clear"} if args.all else {"op": "clear", "id": args.id}
                r = c.force(cmd)
                print(f"cleared {'every client force' if args.all else args.id!r}: "
                      f"{describe(r)}")
                return 0
            if args.client:
                c.declare_client_token(args.client)
            if args.move:
                return move(c, args)
            if args.force is not None:
                cmd = {"op": "set", "id": args.id, "particles": args.particles,
                       "force": args.force}
                if args.client:
                    cmd["client"] = args.client
                what = f"constant force {args.force} N on particles {args.particles}"
            else:
                cmd = spring(args, args.target)
                what = (f"mouse spring on particle {args.particle} toward {args.target}, "
                        f"k = {args.stiffness:g}/s^2, zeta = {args.damping_ratio:g}")
            r = c.force(cmd)
            print(f"{args.id}: {what}: {describe(r)}", flush=True)
            if not args.client:
                return 0
            print(f"holding it as client {args.client!r} "
                  f"({'for %g s' % args.seconds if args.seconds else 'Ctrl-C to release'})",
                  flush=True)
            interrupted = hold(args.seconds)  # without --seconds, Ctrl-C is the way to end
            release(c, args)
            if interrupted and args.seconds:
                raise KeyboardInterrupt  # cut short: exit as interrupted, the force released
            return 0

    return pc.main_guard(run)


def release(c, args):
    try:
        c.force({"op": "clear", "id": args.id})
        print(f"{args.id}: released", flush=True)
    except pc.DaemonError as e:
        # Already gone (cleared by someone else, or released with the token): fine.
        if e.code != "not_found":
            raise


def move(c, args):
    seconds = 5.0 if args.seconds is None else args.seconds
    period = 1.0 / args.rate
    start = time.monotonic()
    r = c.force(spring(args, path_point(args, 0.0)))
    print(f"{args.id}: moving the target along a {args.path} at {args.rate:g} Hz "
          f"({'for %g s' % seconds if seconds else 'until Ctrl-C'}): {describe(r)}", flush=True)
    sent = 1
    interrupted = False
    try:
        while True:
            s = time.monotonic() - start
            if seconds and s >= seconds:
                break
            nxt = start + sent * period
            time.sleep(max(0.0, nxt - time.monotonic()))
            c.put(c.keys.force, spring(args, path_point(args, time.monotonic() - start)))
            sent += 1
    except KeyboardInterrupt:
        interrupted = True
    # Check that the daemon still takes our commands (put gives no feedback).
    if args.keep:
        r = c.force(spring(args, path_point(args, time.monotonic() - start)))
        print(f"{args.id}: kept at its last target after {sent + 1} updates: {describe(r)}")
    else:
        print(f"{args.id}: {sent} updates sent", flush=True)
        release(c, args)
    if interrupted and seconds:
        raise KeyboardInterrupt  # cut short: exit as interrupted, the spring released
    return 0


if __name__ == "__main__":
    sys.exit(main())
