#!/usr/bin/env python3
"""Penalty versus step size: the course notes' particle-on-line experiment, run on a daemon.

A particle of mass m is held to the x axis by a penalty force -k y - kd y' and pulled off it
by a constant force f along y. It settles at y = f / k, and the constraint direction
oscillates at w = sqrt(k / m): to hold the particle within eps of the line against f needs
k >= f / eps, and an explicit integrator then needs h below (its limit) / w. "Really big k,
really small h."

For each k this script
  1. sets penalty.k (and penalty.kd, see --zeta), pauses, resets, and steps with the
     daemon's current integrator at its current dt (the scene's, unless changed; --dt
     overrides) until the particle has settled, using `step n` in chunks while paused
     (deterministic, as fast as the machine goes), and reads y from snapshots: the steady
     offset against f / k;
  2. for --integrator, finds the largest stable dt by bisection on a log scale between
     --dt-lo and --dt-hi: each trial pauses, resets, sets integrator and dt, runs enough
     steps to cover --periods oscillation periods (2 pi / w) and at least --min-steps
     (at most --max-steps), and calls the dt stable if no step failed (a step reply with
     code `blowup`: a step the guard stopped, or one that failed outright) and the
     deviation amplitude sqrt((y - f/k)^2 + (v_y / w)^2), read after 16, 32, 64, ...
     steps and at the end, stayed below --bound * f/k (it starts at f/k); a trial whose
     amplitude has decayed below 1e-12 f/k ends early as stable. The reported h_max is the largest dt
     found stable; the bracket [h_max, h_unstable] has h_unstable / h_max < 1 + --rtol.
At the end the original dt, integrator, penalty.k and penalty.kd are restored, the pulling
force is removed, the simulation is reset to t = 0, and resumed if it was running.

The "theory" column is the exact stability limit of the integrator's step map for the
linear y equation m y'' + c y' + k y = f, with c = penalty.kd plus the scene's drag
coefficients (the eigenvalues are complex only when zeta = c / (2 sqrt(k m)) < 1). For
reference: RK4's region reaches 2.785 on the negative real axis and 2.828 on the imaginary
axis; explicit Euler's is the disc |1 + h lambda| <= 1 (h |lambda| = 2 on a real mode,
never stable undamped); symplectic Euler's undamped limit is h w = 2; implicit Euler is
stable at any h. RK4's region bulges past 2.83 just left of the imaginary axis, which is
why lightly damped modes reach h w of about 2.95.

Usage (with a Python that has the particled_client package: .venv/bin/python, made by
scripts/test, or any environment where `pip install "clients/python[plot]"` ran):
    python scripts/penalty_sweep.py --k 100,1000,10000 --force 10
    python scripts/penalty_sweep.py --k 100,1000 --force 10 --integrator euler --zeta 0.5
    python scripts/penalty_sweep.py --k 1e2,1e3,1e4,1e5 --png sweep.png --json

Exit status (the particled CLI's): 0 when the sweep ran, 1 when no daemon answers or the
simulation lacks what the sweep needs, 2 on bad arguments or an error reply from the daemon,
130 on Ctrl-C (SIGINT; the daemon is restored first).
"""

import argparse
import cmath
import json
import math
import sys

try:
    import particled_client as pc
except ImportError as e:  # a Python without the package
    sys.exit(f"error: {e}: this script needs the particled_client package; run it with "
             ".venv/bin/python (scripts/test makes .venv) or pip install clients/python")

#: A trial whose deviation amplitude fell below this (in units of f/k) is stable.
DECAYED = 1e-12

#: Fixed-step methods whose step map on y' = A y is a polynomial in hA.
POLY = {
    "euler": [1.0, 1.0],
    "midpoint": [1.0, 1.0, 1.0 / 2.0],
    "rk4": [1.0, 1.0, 1.0 / 2.0, 1.0 / 6.0, 1.0 / 24.0],
}


def eigenvalues(k, c, m):
    """Eigenvalues of y' = A y, A = [[0, 1], [-k/m, -c/m]]."""
    g = c / m
    d = cmath.sqrt(complex(g * g / 4.0 - k / m))
    return (-g / 2.0 + d, -g / 2.0 - d)


def spectral_radius(method, h, k, c, m):
    """Spectral radius of the one-step map of `method` for the damped oscillator."""
    w2, g = k / m, c / m
    if method in POLY:
        coeffs = POLY[method]
        return max(abs(sum(a * (h * lam) ** i for i, a in enumerate(coeffs)))
                   for lam in eigenvalues(k, c, m))
    if method == "symplectic_euler":
        # v1 = v0 + h (-w2 y0 - g v0); y1 = y0 + h v1
        m11, m12 = 1.0 - h * h * w2, h * (1.0 - h * g)
        m21, m22 = -h * w2, 1.0 - h * g
        tr, det = m11 + m22, m11 * m22 - m12 * m21
        d = cmath.sqrt(complex(tr * tr / 4.0 - det))
        return max(abs(tr / 2.0 + d), abs(tr / 2.0 - d))
    if method in ("implicit_euler", "bdf2"):
        return 0.0  # backward Euler and BDF2: A-stable
    return None


def theory_hmax(method, k, c, m):
    """Largest h with spectral radius <= 1 (first crossing from h = 0); inf if never
    unstable, 0 if unstable at any h, None for methods without a fixed step map."""
    if method in ("implicit_euler", "bdf2"):
        return math.inf
    if spectral_radius(method, 1e-9, k, c, m) is None:
        return None
    w = math.sqrt(k / m)
    eps = 1e-12

    def unstable(h):
        return spectral_radius(method, h, k, c, m) > 1.0 + eps

    prev = 0.0
    n = 4000
    for i in range(n + 1):
        h = 1e-6 / w * (1e7 ** (i / n))  # 1e-6/w .. 10/w
        if unstable(h):
            if i == 0:
                return 0.0
            lo, hi = prev, h
            for _ in range(200):
                mid = 0.5 * (lo + hi)
                if unstable(mid):
                    hi = mid
                else:
                    lo = mid
                if hi - lo <= 1e-15 * hi:
                    break
            return lo
        prev = h
    return math.inf


def parse_args():
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0] + " Measures the steady offset against f/k and "
        "the largest stable step for each penalty stiffness k.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__[__doc__.index("For each k"):],
    )
    pc.add_connection_args(p)
    e = p.add_argument_group("experiment")
    e.add_argument("--k", type=pc.float_list, default=[100.0, 1000.0, 10000.0],
                   metavar="K1,K2,...", help="penalty stiffnesses in N/m (default 100,1000,10000)")
    e.add_argument("--force", type=float, default=10.0, metavar="F",
                   help="pulling force along y in N (default 10; must be non-zero)")
    e.add_argument("--via", choices=["force", "param"], default="force",
                   help="how to apply the pull: `force` sets a constant client force "
                   "(ForceCmd set, id --force-id) on --particle; `param` sets the scene's "
                   "constant force parameter --pull-param to [0, F, 0] (default force)")
    e.add_argument("--force-id", default="sweep",
                   help="id of the constant force with --via force (default sweep)")
    e.add_argument("--pull-param", default="pull.force",
                   help="the vec3 parameter set with --via param (default pull.force)")
    e.add_argument("--particle", type=int, default=0, help="particle index (default 0)")
    e.add_argument("--penalty", default="penalty", metavar="ID",
                   help="the penalty force's id: its parameters are ID.k and ID.kd "
                   "(default penalty)")
    e.add_argument("--mass", type=pc.positive_float, default=1.0,
                   help="the particle's mass m in kg, for w = sqrt(k/m) (default 1, the "
                   "scene's; the daemon does not report masses)")
    e.add_argument("--zeta", type=float, default=None,
                   help="set the penalty damping for each k so that the y mode has damping "
                   "ratio ZETA: kd = 2 ZETA sqrt(k m) minus the scene's drag coefficients "
                   "(never below 0). Without it, kd stays at the daemon's value (the "
                   "scene's 20 N s/m), so zeta = (kd + drag) / (2 sqrt(k m)) falls with k")
    e.add_argument("--extra-damping", type=float, default=None, metavar="C",
                   help="damping along y besides the penalty's, in N s/m; by default the sum "
                   "of the daemon's drag coefficients (parameters <id>.kd documented as "
                   "drag, e.g. air.kd = 1)")
    s = p.add_argument_group("steady offset")
    s.add_argument("--dt", type=pc.positive_float, default=None,
                   help="step for the offset runs (default: the daemon's dt at start)")
    s.add_argument("--settle-tol", type=pc.positive_float, default=1e-9,
                   help="settled when over the last chunk y changed by less than TOL |y| "
                   "and |v_y| / w < TOL |y|, after at least ln(1/TOL) / sigma s "
                   "(sigma: slowest decay rate) (default 1e-9)")
    s.add_argument("--max-settle", type=pc.positive_float, default=60.0, metavar="SECONDS",
                   help="give up settling after this much simulated time (default 60)")
    b = p.add_argument_group("stability search")
    b.add_argument("--integrator", default=None,
                   help="integrator for the stability search (euler, symplectic_euler, "
                   "midpoint, rk4, dopri5, dop853, implicit_euler, bdf2; default: the daemon's "
                   "current)")
    b.add_argument("--dt-lo", type=pc.positive_float, default=1e-4,
                   help="lower end of the bisection (default 1e-4 s)")
    b.add_argument("--dt-hi", type=pc.positive_float, default=1.0,
                   help="upper end of the bisection (default 1 s, the daemon's maximum)")
    b.add_argument("--rtol", type=pc.positive_float, default=1e-3,
                   help="stop bisecting when dt_unstable / dt_stable < 1 + RTOL "
                   "(default 1e-3)")
    b.add_argument("--periods", type=pc.positive_float, default=20.0,
                   help="oscillation periods 2 pi / w to run per trial (default 20)")
    b.add_argument("--min-steps", type=int, default=20000,
                   help="at least this many steps per trial (default 20000): a step map "
                   "with spectral radius 1 + e needs about ln(BOUND) / e steps to be "
                   "caught, so this sets how far above the true limit a weakly unstable "
                   "dt can pass for stable")
    b.add_argument("--max-steps", type=int, default=100000,
                   help="at most this many steps per trial (default 100000)")
    b.add_argument("--bound", type=pc.positive_float, default=10.0,
                   help="unstable when the deviation amplitude exceeds BOUND * f/k "
                   "(it starts at f/k; default 10)")
    o = p.add_argument_group("output")
    o.add_argument("--json", action="store_true",
                   help="print the results as one JSON document instead of the table")
    o.add_argument("--png", metavar="FILE",
                   help="save a log-log plot of offset vs k and largest stable dt vs k")
    o.add_argument("--leave-paused", action="store_true",
                   help="leave the simulation paused at t = 0 instead of resuming it")
    o.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    args = p.parse_args()
    if args.force == 0 or not math.isfinite(args.force):
        p.error("--force must be a finite non-zero number")
    if any(not (k > 0 and math.isfinite(k)) for k in args.k):
        p.error("--k values must be positive")
    if args.dt_lo >= args.dt_hi:
        p.error("--dt-lo must be below --dt-hi")
    if args.min_steps < 1 or args.max_steps < args.min_steps:
        p.error("need 1 <= --min-steps <= --max-steps")
    if args.zeta is not None and not (args.zeta >= 0 and math.isfinite(args.zeta)):
        p.error("--zeta must be >= 0")
    return args


class Sweep:
    def __init__(self, client, args, info):
        self.c = client
        self.a = args
        self.f = args.force
        self.m = args.mass
        self.kname = f"{args.penalty}.k"
        self.kdname = f"{args.penalty}.kd"
        names = {p["name"]: p for p in info["params"]}
        for n in (self.kname, self.kdname):
            if n not in names:
                raise pc.ClientError(
                    "not_found", f"the simulation has no parameter '{n}' (see --penalty)")
        if args.via == "param" and args.pull_param not in names:
            raise pc.ClientError(
                "not_found", f"the simulation has no parameter '{args.pull_param}'")
        if args.extra_damping is not None:
            self.extra = args.extra_damping
            self.extra_from = "--extra-damping"
        else:
            drags = [n for n, p in names.items()
                     if n.endswith(".kd") and n != self.kdname and "drag" in p["doc"].lower()]
            self.extra = sum(float(names[n]["value"]) for n in drags)
            self.extra_from = " + ".join(drags) if drags else "none"
        self.integrators = info["integrators"]
        self.stab_integrator = args.integrator or info["integrator"]
        if self.stab_integrator not in self.integrators:
            raise pc.ClientError(
                "bad_request", f"unknown integrator '{self.stab_integrator}' (known: "
                + ", ".join(self.integrators) + ")")
        self.offset_integrator = info["integrator"]
        self.offset_dt = args.dt or info["dt"]
        self.kd_scene = float(names[self.kdname]["value"])

    def log(self, msg):
        if not self.a.quiet:
            sys.stderr.write(msg + "\n")
            sys.stderr.flush()

    def state(self):
        s = self.c.snapshot()
        i = self.a.particle
        if i >= len(s["x"]):
            raise pc.ClientError("not_found", f"no particle {i} (the scene has {len(s['x'])})")
        return s["t"], s["x"][i][1], s["v"][i][1]

    def run_steps(self, n):
        """`step n` while paused; None when done, else the daemon's failure message (a
        step reply with code `blowup`: a blow-up or a failed step)."""
        # Allow for slow steps: a generous timeout that grows with n.
        timeout = max(self.c.timeout, 10.0 + n * 1e-4)
        try:
            self.c.step(n, timeout=timeout)
            return None
        except pc.DaemonError as e:
            if e.code == "blowup":
                return e.message
            raise

    def damping(self, k):
        """(penalty kd, total c along y, zeta) for stiffness k."""
        if self.a.zeta is None:
            kd = self.kd_scene
        else:
            kd = max(0.0, 2.0 * self.a.zeta * math.sqrt(k * self.m) - self.extra)
        c = kd + self.extra
        return kd, c, c / (2.0 * math.sqrt(k * self.m))

    def settle(self, k, kd, c):
        """Runs at the offset integrator and dt until settled; (y, v, t, settled, note)."""
        a, dt = self.a, self.offset_dt
        w = math.sqrt(k / self.m)
        self.c.param_set({self.kname: k, self.kdname: kd, "dt": dt,
                          "integrator": self.offset_integrator})
        self.c.reset()
        sigma = min(-lam.real for lam in eigenvalues(k, c, self.m))
        t_min = math.log(1.0 / a.settle_tol) / sigma if sigma > 0 else a.max_settle
        chunk_t = max(0.05, 2.0 * 2.0 * math.pi / w, 0.1 * min(t_min, a.max_settle))
        chunk = max(1, math.ceil(chunk_t / dt))
        t, y, v = self.state()
        while True:
            failed = self.run_steps(chunk)
            if failed:
                return None, None, t, False, f"at dt = {dt:g}: {failed}"
            t, y_new, v = self.state()
            dy, y = abs(y_new - y), y_new
            quiet = dy <= a.settle_tol * abs(y) and abs(v) / w <= a.settle_tol * abs(y)
            if t >= min(t_min, a.max_settle) and quiet:
                return y, v, t, True, ""
            if t >= a.max_settle:
                return y, v, t, False, f"not settled after {t:g} s"

    def trial(self, k, dt):
        """(stable, steps run, why) for one step size."""
        a = self.a
        w = math.sqrt(k / self.m)
        yss = self.f / k
        self.c.param_set({"dt": dt, "integrator": self.stab_integrator})
        self.c.reset()
        total = math.ceil(a.periods * 2.0 * math.pi / w / dt)
        total = min(max(total, a.min_steps), a.max_steps)
        done = 0
        amp = 1.0
        while done < total:
            # Chunks of 16, 16, 32, 64, ... steps: a fast decay is seen before it underflows.
            n = min(max(16, done), total - done)
            failed = self.run_steps(n)
            if failed:
                return False, done + n, failed
            done += n
            _, y, v = self.state()
            amp = math.hypot(y - yss, v / w) / abs(yss)
            if not math.isfinite(amp) or amp > a.bound:
                return False, done, f"amplitude {amp:.3g} f/k"
            if amp < DECAYED:
                # Decayed by 12 orders of magnitude: stable, and nothing more to learn.
                return True, done, f"amplitude {amp:.3g} f/k (decayed)"
        return True, done, f"amplitude {amp:.3g} f/k"

    def largest_stable_dt(self, k):
        a = self.a
        trials = []

        def judge(dt):
            ok, n, why = self.trial(k, dt)
            trials.append({"dt": dt, "stable": ok, "steps": n, "why": why})
            return ok

        lo, hi = a.dt_lo, a.dt_hi
        if judge(hi):
            return hi, [hi, None], "stable_at_dt_hi", trials
        if not judge(lo):
            return None, [None, lo], "unstable_at_dt_lo", trials
        while hi / lo > 1.0 + a.rtol:
            mid = math.sqrt(lo * hi)
            if judge(mid):
                lo = mid
            else:
                hi = mid
        return lo, [lo, hi], "bracketed", trials

    def measure(self, k):
        w = math.sqrt(k / self.m)
        kd, c, zeta = self.damping(k)
        self.log(f"k = {k:g}: settling with {self.offset_integrator} at dt = "
                 f"{self.offset_dt:g} (kd = {kd:g}, zeta = {zeta:.3g})")
        y, v, t, settled, note = self.settle(k, kd, c)
        fk = self.f / k
        rel = None if y is None else (y - fk) / fk
        self.log(f"k = {k:g}: bisecting dt for {self.stab_integrator}")
        hmax, bracket, status, trials = self.largest_stable_dt(k)
        th = theory_hmax(self.stab_integrator, k, c, self.m)
        fin = th is not None and math.isfinite(th)
        return {
            "k": k,
            "w": w,
            "kd": kd,
            "c": c,
            "zeta": zeta,
            "f_over_k": fk,
            "offset": y,
            "v_end": v,
            "rel_err": rel,
            "settled": settled,
            "settle_t": t,
            "note": note,
            "hmax": hmax,
            "hmax_bracket": bracket,
            "hmax_status": status,
            "hmax_w": None if hmax is None else hmax * w,
            "theory_hmax": th if fin else None,
            "theory_hmax_w": th * w if fin else None,
            "theory_note": ("" if fin else "unconditionally stable" if th == math.inf
                            else "no fixed step map (adaptive)"),
            "steps_per_second": None if not hmax else 1.0 / hmax,
            "trials": len(trials),
            "trial_log": trials,
        }


def fmt(x, spec=".4g"):
    if x is None:
        return "-"
    return format(x, spec)


def print_table(doc):
    r0 = doc
    print(f"particle-on-line on {r0['sim']}: f = {r0['force']:g} N along y, m = {r0['mass']:g} kg, "
          f"damping besides the penalty {r0['extra_damping']:g} N s/m ({r0['extra_from']})")
    print(f"offset runs: {r0['offset_integrator']} at dt = {r0['offset_dt']:g} s; stability: "
          f"{r0['integrator']}, bisection in [{r0['dt_lo']:g}, {r0['dt_hi']:g}] s to "
          f"rtol {r0['rtol']:g}, trials of max({r0['periods']:g} periods, {r0['min_steps']}) "
          f"steps, bound {r0['bound']:g} f/k")
    head = ["k", "w", "kd", "zeta", "f/k", "offset", "rel.err", "h_max", "h_max*w",
            "theory*w", "steps/s"]
    rows = []
    for r in doc["results"]:
        hm = fmt(r["hmax"])
        if r["hmax_status"] == "stable_at_dt_hi":
            hm = ">=" + hm
        elif r["hmax_status"] == "unstable_at_dt_lo":
            hm = f"<{doc['dt_lo']:g}"
        theory = fmt(r["theory_hmax_w"], ".4f") if r["theory_hmax_w"] is not None else (
            "inf" if r["theory_note"] == "unconditionally stable" else "-")
        rows.append([fmt(r["k"]), fmt(r["w"]), fmt(r["kd"]), fmt(r["zeta"], ".3f"),
                     fmt(r["f_over_k"], ".6g"), fmt(r["offset"], ".6g"),
                     fmt(r["rel_err"], ".2e") + ("" if r["settled"] else "*"),
                     hm, (">=" if r["hmax_status"] == "stable_at_dt_hi" else "")
                     + fmt(r["hmax_w"], ".4f"), theory,
                     fmt(r["steps_per_second"], ".4g")])
    widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(head)]
    print("  ".join(h.rjust(wd) for h, wd in zip(head, widths)))
    for row in rows:
        print("  ".join(c.rjust(wd) for c, wd in zip(row, widths)))
    notes = [f"k = {r['k']:g}: {r['note']}" for r in doc["results"] if r["note"]]
    if notes:
        print("* " + "; ".join(notes))
    print("h_max*w vs the known limits: rk4 2.785 (real axis), 2.828 (imaginary axis); "
          "euler h|lambda| = 2 on a real mode, 0 undamped; theory*w is exact for these "
          "damped eigenvalues.")


def save_png(doc, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rs = doc["results"]
    ks = [r["k"] for r in rs]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
    off = [(r["k"], abs(r["offset"])) for r in rs if r["offset"] is not None]
    ax1.loglog(ks, [abs(r["f_over_k"]) for r in rs], "k--", label="f / k")
    if off:
        ax1.loglog(*zip(*off), "o", label=f"measured ({doc['offset_integrator']}, "
                   f"dt={doc['offset_dt']:g})")
    ax1.set_xlabel("penalty k (N/m)")
    ax1.set_ylabel("steady offset |y| (m)")
    ax1.set_title(f"offset from the line, f = {doc['force']:g} N")
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend()
    hm = [(r["k"], r["hmax"]) for r in rs if r["hmax"] is not None]
    th = [(r["k"], r["theory_hmax"]) for r in rs if r["theory_hmax"] is not None]
    if th:
        ax2.loglog(*zip(*th), "k--", label="theory (damped eigenvalues)")
    if hm:
        ax2.loglog(*zip(*hm), "o", label="measured (bisection)")
    ax2.set_xlabel("penalty k (N/m)")
    ax2.set_ylabel("largest stable dt (s)")
    ax2.set_title(f"{doc['integrator']}: largest stable step")
    ax2.grid(True, which="both", alpha=0.3)
    ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main():
    args = parse_args()

    def run():
        with pc.connect(args) as c:
            info = c.info()
            sweep = Sweep(c, args, info)
            restore_names = ["dt", "integrator", sweep.kname, sweep.kdname]
            if args.via == "param":
                restore_names.append(args.pull_param)
            original = c.param_get(restore_names)
            snap = c.snapshot()
            if args.via == "force" and any(f.get("id") == args.force_id for f in snap["forces"]):
                raise pc.ClientError(
                    "incorrect_state",
                    f"a force with id '{args.force_id}' is already active; clear it or "
                    "choose --force-id")
            others = [f.get("id") for f in snap["forces"]]
            if others:
                sweep.log("warning: other client forces are active and act on the "
                          "particle: " + ", ".join(map(str, others)))
            was_paused = c.is_paused()
            results = []
            installed = False
            try:
                c.pause()
                pull = [0.0, args.force, 0.0]
                if args.via == "force":
                    c.force({"op": "set", "id": args.force_id,
                             "particles": [args.particle], "force": pull})
                else:
                    c.param_set({args.pull_param: pull})
                installed = True
                for k in args.k:
                    results.append(sweep.measure(k))
            finally:
                # Leave the daemon as it was (parameters), at t = 0, running if it ran.
                try:
                    if installed and args.via == "force":
                        c.force({"op": "clear", "id": args.force_id})
                    c.param_set(original)
                    c.reset()
                    if not was_paused and not args.leave_paused:
                        c.resume()
                except pc.ClientError as e:
                    sys.stderr.write(f"warning: restoring the daemon failed: {e}\n")
            doc = {
                "sim": c.root,
                "force": args.force,
                "via": args.via,
                "mass": args.mass,
                "extra_damping": sweep.extra,
                "extra_from": sweep.extra_from,
                "zeta_option": args.zeta,
                "offset_integrator": sweep.offset_integrator,
                "offset_dt": sweep.offset_dt,
                "settle_tol": args.settle_tol,
                "integrator": sweep.stab_integrator,
                "dt_lo": args.dt_lo,
                "dt_hi": args.dt_hi,
                "rtol": args.rtol,
                "periods": args.periods,
                "min_steps": args.min_steps,
                "max_steps": args.max_steps,
                "bound": args.bound,
                "restored": original,
                "results": results,
            }
            if args.png:
                save_png(doc, args.png)
            if args.json:
                print(json.dumps(doc, indent=2))
            else:
                print_table(doc)
                if args.png:
                    print(f"plot: {args.png}")
            return 0

    return pc.main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
