#!/usr/bin/env python3
"""Watch a particled daemon live: one line per State (or --stats) message, or a plot.

Usage (with a Python that has the particled_client package: .venv/bin/python, made by
scripts/test, or any environment where `pip install "clients/python[plot]"` ran):
    python scripts/watch.py                          # state lines until Ctrl-C
    python scripts/watch.py --stats                  # stats lines (10 Hz)
    python scripts/watch.py --packed                 # the same states from P/state/packed
    python scripts/watch.py --packed f32             # ... rounded to float32, half the bytes
    python scripts/watch.py --particles 0,3 --seconds 5
    python scripts/watch.py --seconds 2 --png y.png  # record 2 s headless, plot y(t)
    python scripts/watch.py --seconds 2 --png x.png --coord x --quiet

State lines show the tick, the simulated time t, and for each chosen particle its position
(and velocity, when the daemon publishes velocities). Stats lines show the tick, t, paused,
integrator, dt, real-time factor (measured/target), step time p50/p99/max and lateness p99
in microseconds, missed steps and the total energy.

With --packed the script subscribes to P/state/packed instead of P/state (the protocol
addition state.packed: the same states with x and v as little-endian float64 binaries) and
reads the arrays with numpy, without decoding 3n numbers one by one; --packed f32 subscribes
to P/state/packed/f32 (state.packed.f32: float32, half the bytes). It fails (status 1) if
the daemon does not list the addition in info.additions.

The daemon publishes a State only when the simulation moved: a paused daemon sends none
(stats keep coming). With --png the script records for --seconds (or until Ctrl-C) with
matplotlib's Agg backend (no display needed) and saves one curve per chosen particle of the
chosen coordinate against t; it fails (status 1) if no state arrived.

Exit status (the particled CLI's): 0 ok (also at the Ctrl-C that ends watching), 1 no
daemon answered, nothing recorded for --png, or another failure, 2 bad arguments or an error
reply, 130 Ctrl-C (SIGINT) before watching began.
"""

import argparse
import math
import queue
import sys
import time

try:
    import particled_client as pc
except ImportError as e:  # a Python without the package
    sys.exit(f"error: {e}: this script needs the particled_client package; run it with "
             ".venv/bin/python (scripts/test makes .venv) or pip install clients/python")

COORDS = {"x": 0, "y": 1, "z": 2}


def parse_args():
    p = argparse.ArgumentParser(
        description="Print a particled daemon's state or stats live, one line per message, "
        "or record for a while and save a plot.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__[__doc__.index("State lines"):],
    )
    pc.add_connection_args(p)
    p.add_argument("--stats", action="store_true",
                   help="print the Stats messages instead of the State messages")
    p.add_argument("--packed", nargs="?", const="f64", choices=["f64", "f32"], default=None,
                   help="subscribe to the packed states (P/state/packed, or "
                   "P/state/packed/f32 with f32) and decode their arrays with numpy")
    p.add_argument("--particles", type=pc.int_list, default=None, metavar="I,J,...",
                   help="particle indices to show and plot (default: all, at most 4 "
                   "printed per line unless listed)")
    p.add_argument("--coord", choices=sorted(COORDS), default="y",
                   help="coordinate plotted against t with --png (default y)")
    p.add_argument("--seconds", type=pc.positive_float, default=None,
                   help="stop after this many wall-clock seconds (default: until Ctrl-C)")
    p.add_argument("--png", metavar="FILE",
                   help="record State messages and save a plot of the coordinate of each "
                   "particle against t (headless)")
    p.add_argument("--quiet", action="store_true",
                   help="do not print one line per message (useful with --png)")
    args = p.parse_args()
    if args.png and args.stats:
        p.error("--png plots State messages; drop --stats")
    if args.packed and args.stats:
        p.error("--packed is an encoding of State messages; drop --stats")
    return args


def fmt_vec(v):
    return "(" + ", ".join(f"{c: .6g}" for c in v) + ")"


def state_line(msg, chosen):
    xs, vs = msg.get("x", []), msg.get("v")
    idx = chosen if chosen is not None else list(range(min(len(xs), 4)))
    parts = [f"tick {msg['tick']:>8}", f"t {msg['t']:10.4f}"]
    for i in idx:
        if i >= len(xs):
            continue
        s = f"p{i} x={fmt_vec(xs[i])}"
        if vs is not None:
            s += f" v={fmt_vec(vs[i])}"
        parts.append(s)
    if chosen is None and len(xs) > len(idx):
        parts.append(f"(+{len(xs) - len(idx)} more; use --particles)")
    return "  ".join(parts)


def decode_state(msg):
    """A State's tick, t, x and v; from a packed State, x and v are numpy views (n, 3)."""
    if pc.is_packed(msg):
        x, v = pc.packed_arrays(msg)
        return {"tick": msg["tick"], "t": msg["t"], "x": x, "v": v}
    return msg


def stats_line(m):
    su, lu = m.get("step_us", {}), m.get("late_us", {})
    e = m.get("energy", {})
    line = (f"tick {m['tick']:>8}  t {m['t']:10.4f}  {'paused ' if m['paused'] else 'running'}"
            f"  {m['integrator']} dt={m['dt']:g}  rtf {m['rtf']:.3f}/{m['rtf_target']:g}"
            f"  step_us p50={su.get('p50', math.nan):.1f} p99={su.get('p99', math.nan):.1f}"
            f" max={su.get('max', math.nan):.1f}  late_us p99={lu.get('p99', math.nan):.1f}"
            f"  missed {m.get('missed', 0)}  E={e.get('total', math.nan):.6g}")
    if m.get("cg"):
        line += f"  cg {m['cg']['iters']} it r={m['cg']['residual']:.2e}"
    return line


def save_png(path, records, chosen, coord, root):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = COORDS[coord]
    n = len(records[0][1])
    idx = chosen if chosen is not None else list(range(n))
    ts = [t for t, _ in records]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i in idx:
        if i < n:
            ax.plot(ts, [xs[i][c] for _, xs in records], label=f"particle {i}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"{coord} (m)")
    ax.set_title(f"{root}: {coord} against t ({len(records)} states)")
    ax.grid(True, alpha=0.3)
    if len(idx) <= 12:
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main():
    args = parse_args()

    def run():
        with pc.connect(args) as c:
            info = c.info()  # fail early (and clearly) if the simulation does not answer
            addition = {"f64": pc.states.ADDITION, "f32": pc.states.ADDITION_F32}.get(args.packed)
            if addition and addition not in info.get("additions", []):
                raise pc.ClientError(
                    "unsupported", f"{c.root} does not publish {addition} (its "
                    f"info.additions: {info.get('additions', [])})")
            if args.stats:
                key = c.keys.stats
            elif args.packed == "f32":
                key = c.keys.state_packed_f32
            else:
                key = c.keys.state_packed if args.packed else c.keys.state
            inbox = queue.Queue()
            sub = c.session.declare_subscriber(
                key, lambda sample: inbox.put(sample.payload.to_bytes()))
            records = []
            deadline = None if args.seconds is None else time.monotonic() + args.seconds
            try:
                while deadline is None or time.monotonic() < deadline:
                    wait = 0.2 if deadline is None else max(0.0, deadline - time.monotonic())
                    try:
                        raw = inbox.get(timeout=min(0.2, wait))
                    except queue.Empty:
                        continue
                    try:
                        msg = pc.unpack(raw)
                        if not args.stats:
                            msg = decode_state(msg)
                    except Exception:
                        sys.stderr.write("warning: undecodable message skipped\n")
                        continue
                    if args.png:
                        records.append((msg["t"], msg["x"]))
                    if not args.quiet:
                        line = stats_line(msg) if args.stats else state_line(msg, args.particles)
                        print(line, flush=True)
            except KeyboardInterrupt:
                if not args.png:
                    return 0
            finally:
                sub.undeclare()
            if args.png:
                if not records:
                    raise pc.ClientError(
                        "no_data", f"no State message on {key} while recording (is the "
                        "simulation paused? it publishes only when it moves)")
                save_png(args.png, records, args.particles, args.coord, c.root)
                print(f"saved {args.png}: {len(records)} states, t = {records[0][0]:.4g} .. "
                      f"{records[-1][0]:.4g} s", flush=True)
            return 0

    return pc.main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
