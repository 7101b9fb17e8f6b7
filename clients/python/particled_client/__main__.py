"""`python -m particled_client`: print what a running daemon reports about itself."""

import argparse
import json
import sys

from . import add_connection_args, connect, main_guard


def main(argv=None):
    parser = argparse.ArgumentParser(
        prog="python -m particled_client",
        description="Print a running particled daemon's info: protocol, integrators, keys, "
        "and every parameter with its value and range.",
        epilog="Exit status: 0 ok, 1 no daemon answered (or another failure), 2 bad "
        "arguments or an error reply, 130 Ctrl-C (the particled CLI's).",
    )
    add_connection_args(parser)
    parser.add_argument("--json", action="store_true", help="print the Info reply as JSON")
    args = parser.parse_args(argv)

    def run():
        with connect(args) as c:
            info = c.info()
            if args.json:
                print(json.dumps(info, indent=2))
                return 0
            print(f"{c.root}: protocol {info['protocol']}, particled {info['version']}, "
                  f"{info['particles']} particle(s), integrator {info['integrator']}, "
                  f"dt {info['dt']:g} s, rtf {info['rtf_target']:g}")
            for name, key in c.keys.as_dict().items():
                print(f"  key {name:<12} {key}")
            for p in info["params"]:
                rng = ""
                if "min" in p or "max" in p:
                    # `(` when the value must be above min (info.min_exclusive), as dt's (0, 1].
                    opening = "(" if p.get("min_exclusive") else "["
                    rng = f" {opening}{p.get('min', '')}, {p.get('max', '')}]"
                print(f"  {p['name']:<24} {p['type']:<6} {json.dumps(p['value']):<18}{rng}  "
                      f"{p['doc']}")
            return 0

    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
