"""Unit tests of particled_client that need no daemon: the key space from `info`, the exit
statuses, the Zenoh configuration and the argument types. tests/python_scripts/ runs them
(`python -m unittest discover -s clients/python/tests`)."""

import argparse
import json
import pathlib
import signal
import subprocess
import sys
import unittest

import particled_client as pc


class KeysFromInfo(unittest.TestCase):
    def test_listed_keys_are_used_as_given(self):
        info = {
            "name": "line",
            "keys": {
                "state": "lab/line/out/state",
                "stats": "lab/line/out/stats",
                "events": "lab/line/out/events",
                "force": "lab/line/in/force",
                "param": "lab/line/in/param",
                "control": "lab/line/in/control",
                "snapshot": "lab/line/snap",
                "clients": "lab/line/who/*",
            },
        }
        keys = pc.Keys.from_info(info, "lab/line/info")
        self.assertEqual(keys.root, "lab/line")
        self.assertEqual(keys.state, "lab/line/out/state")
        self.assertEqual(keys.force, "lab/line/in/force")
        self.assertEqual(keys.control, "lab/line/in/control")
        self.assertEqual(keys.snapshot, "lab/line/snap")
        self.assertEqual(keys.client("me"), "lab/line/who/me")
        # Not listed: where PROTOCOL.md puts them, under the key the reply came on.
        self.assertEqual(keys.info, "lab/line/info")
        self.assertEqual(keys.alive, "lab/line/alive")

    def test_unlisted_keys_follow_the_reply_key(self):
        keys = pc.Keys.from_info({"name": "s"}, "a/b/s/info")
        self.assertEqual(keys.root, "a/b/s")
        self.assertEqual(keys.as_dict(), {
            "state": "a/b/s/state",
            "state_packed": "a/b/s/state/packed",
            "state_packed_f32": "a/b/s/state/packed/f32",
            "stats": "a/b/s/stats",
            "events": "a/b/s/events",
            "force": "a/b/s/cmd/force",
            "param": "a/b/s/cmd/param",
            "control": "a/b/s/cmd/control",
            "info": "a/b/s/info",
            "snapshot": "a/b/s/snapshot",
            "alive": "a/b/s/alive",
            "clients": "a/b/s/clients/*",
        })
        self.assertEqual(keys.client("c1"), "a/b/s/clients/c1")

    def test_a_client_name_is_one_plain_segment(self):
        keys = pc.Keys("p/s")
        for bad in ["", "a/b", "*", "x$y", "q?"]:
            with self.assertRaises(ValueError, msg=bad):
                keys.client(bad)


class ExitStatuses(unittest.TestCase):
    """The particled CLI's: 0 ok, 1 unreachable or another failure, 2 usage or an error
    reply, death by SIGINT on Ctrl-C."""

    def guard(self, exc):
        def main():
            raise exc

        return pc.main_guard(main)

    def test_statuses(self):
        self.assertEqual((pc.EXIT_OK, pc.EXIT_FAILURE, pc.EXIT_UNREACHABLE, pc.EXIT_REJECTED,
                          pc.EXIT_USAGE, pc.EXIT_INTERRUPTED), (0, 1, 1, 2, 2, 130))
        self.assertEqual(self.guard(pc.DaemonError("not_found", "no force 'x'")), 2)
        self.assertEqual(self.guard(pc.Unreachable("nothing there")), 1)
        self.assertEqual(self.guard(pc.ClientError("ambiguous", "two")), 1)
        self.assertEqual(pc.main_guard(lambda: None), 0)
        self.assertEqual(pc.main_guard(lambda: 5), 5)

    def test_ctrl_c_ends_the_process_by_sigint_after_cleanup(self):
        code = (
            "import particled_client as pc\n"
            "def main():\n"
            "    try:\n"
            "        raise KeyboardInterrupt\n"
            "    finally:\n"
            "        print('cleaned up', flush=True)\n"
            "pc.main_guard(main)\n"
            "print('not reached')\n"
        )
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             timeout=60)
        self.assertEqual(out.returncode, -signal.SIGINT, out.stderr)
        self.assertEqual(out.stdout, "cleaned up\n")
        self.assertEqual(out.stderr, "interrupted\n")

    def test_usage_errors_exit_2(self):
        out = subprocess.run([sys.executable, "-m", "particled_client", "--timeout", "0"],
                             capture_output=True, text=True, timeout=60)
        self.assertEqual(out.returncode, pc.EXIT_USAGE, out.stderr)
        self.assertIn("--timeout", out.stderr)


class Connection(unittest.TestCase):
    def parse(self, argv):
        p = argparse.ArgumentParser()
        pc.add_connection_args(p)
        return p.parse_args(argv)

    def test_defaults_are_the_cli_s(self):
        args = self.parse([])
        self.assertEqual((args.connect, args.listen, args.zenoh, args.mode, args.sim),
                         (None, None, None, None, None))
        self.assertEqual((args.prefix, args.timeout), ("particled", 5.0))
        conf = pc.zenoh_config()
        self.assertEqual(json.loads(conf.get_json("mode")), "client")
        self.assertEqual(json.loads(conf.get_json("connect/endpoints")), ["tcp/127.0.0.1:7447"])
        self.assertEqual(json.loads(conf.get_json("scouting/multicast/enabled")), False)

    def test_options_replace_the_defaults(self):
        conf = pc.zenoh_config(None, ["tcp/127.0.0.1:9000"], ["tcp/127.0.0.1:9001"], "peer")
        self.assertEqual(json.loads(conf.get_json("mode")), "peer")
        self.assertEqual(json.loads(conf.get_json("connect/endpoints")), ["tcp/127.0.0.1:9000"])
        self.assertEqual(json.loads(conf.get_json("listen/endpoints")), ["tcp/127.0.0.1:9001"])

    def test_a_zenoh_file_decides_unless_overridden(self):
        root = pathlib.Path(__file__).resolve().parents[3]  # clients/python/tests/ -> the checkout
        path = root / "config" / "zenoh" / "client.json5"
        conf = pc.zenoh_config(path)
        self.assertEqual(json.loads(conf.get_json("mode")), "client")
        conf = pc.zenoh_config(path, ["tcp/127.0.0.1:9002"])
        self.assertEqual(json.loads(conf.get_json("connect/endpoints")), ["tcp/127.0.0.1:9002"])

    def test_a_prefix_with_wildcards_is_refused(self):
        for bad in ["", "a/*", "a//b", "/a", "x$"]:
            with self.assertRaises(pc.ClientError, msg=bad):
                pc.client.check_prefix(bad)
        pc.client.check_prefix("lab/particled")


class ArgumentTypes(unittest.TestCase):
    def test_vec3(self):
        self.assertEqual(pc.vec3("1, 2,-3.5"), [1.0, 2.0, -3.5])
        for bad in ["1,2", "1,2,3,4", "a,b,c", "1,inf,2"]:
            with self.assertRaises(argparse.ArgumentTypeError, msg=bad):
                pc.vec3(bad)

    def test_lists_and_numbers(self):
        self.assertEqual(pc.int_list("0,3"), [0, 3])
        self.assertEqual(pc.float_list("1e2,1e3"), [100.0, 1000.0])
        self.assertEqual(pc.positive_float("0.5"), 0.5)
        for f, bad in [(pc.int_list, "-1"), (pc.int_list, ""), (pc.float_list, "x"),
                       (pc.positive_float, "0"), (pc.positive_float, "nan")]:
            with self.assertRaises(argparse.ArgumentTypeError, msg=bad):
                f(bad)


if __name__ == "__main__":
    unittest.main()
