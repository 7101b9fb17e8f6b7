"""Why a request failed, and the exit statuses the Python clients share with the particled CLI.

The statuses are the `particled` binary's (src/client/error.rs, `ClientError::exit_code`, and clap's
usage errors), so a shell script can treat `particled force ...` and `scripts/drag.py ...`
alike:

    EXIT_OK           0    done
    EXIT_FAILURE      1    no session, no daemon, no reply, or another failure on this side
    EXIT_UNREACHABLE  1    (the same status: nothing answered)
    EXIT_REJECTED     2    the daemon answered with an error {code, message}
    EXIT_USAGE        2    bad arguments (argparse's status, like clap's)
    EXIT_INTERRUPTED  130  Ctrl-C: the process ends by SIGINT, as the CLI does, which a shell
                           reports as 128 + 2 (SIGTERM likewise: 143)

`main_guard()` turns the exceptions below into one line `error: <code>: <message>` on stderr
and those statuses, without a traceback.
"""

import os
import signal
import sys

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_UNREACHABLE = 1
EXIT_REJECTED = 2
EXIT_USAGE = 2
EXIT_INTERRUPTED = 128 + signal.SIGINT


class ClientError(Exception):
    """A request that did not produce what was asked, for a reason found on this side (no
    Zenoh session, an undecodable reply, several simulations where one was needed, ...).
    Exit status 1."""

    exit_code = EXIT_FAILURE

    def __init__(self, code, message):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


class DaemonError(ClientError):
    """The daemon's error reply {code, message}; `code` is one of docs/messages.md's
    (bad_request, not_found, out_of_range, incorrect_state, unsupported, blowup, internal):
    `blowup` when the simulation stopped a `step` or `run_until` at a step that blew up or
    failed. Exit status 2."""

    exit_code = EXIT_REJECTED


class Unreachable(ClientError):
    """Nothing answered: no Zenoh session to the endpoint, no daemon there, or no simulation of
    that name. Exit status 1."""

    exit_code = EXIT_UNREACHABLE

    def __init__(self, message):
        super().__init__("unreachable", message)


def _die_of(signum):
    """Ends the process by `signum` with its default action, as an unhandled Ctrl-C does: the
    parent (a shell loop, a test) sees the signal, not an ordinary exit."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:
            pass
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)


def main_guard(main):
    """Runs `main()` and returns its exit status (None counts as 0).

    An error becomes `error: <code>: <message>` on stderr and its exit status. Ctrl-C (a
    KeyboardInterrupt that `main` did not handle itself) prints `interrupted` and ends the
    process by SIGINT once `with` blocks and `finally` clauses have run (forces released,
    parameters restored). SIGTERM is handled the same way, ending by SIGTERM."""
    received = {"signal": signal.SIGINT}

    def on_term(signum, frame):
        received["signal"] = signum
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    try:
        status = main()
    except ClientError as e:
        sys.stderr.write(f"error: {e.code}: {e.message}\n")
        return e.exit_code
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        _die_of(received["signal"])
        return 128 + received["signal"]  # where the signal does not end the process
    except BrokenPipeError:
        # stdout went away (`| head`): not an error. Keep Python from complaining at exit.
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return EXIT_OK
    return EXIT_OK if status is None else status
