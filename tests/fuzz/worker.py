"""The child that runs `deco` commands in-process for the CLI fuzz tier
(tests/fuzz/commands.py starts it under resource limits). It reads one JSON request
a line on fd IN ({argv, cwd, out, err}), runs ``deco_tools.cli.main(argv)`` with its
stdout and stderr (the file descriptors: what C code writes too) going to the named
files, and answers one JSON line on fd OUT: {rc, escaped}, ``escaped`` the traceback
of an exception that left main (what the user would see), else null."""

import json
import os
import sys
import traceback


def run_one(request: dict) -> dict:
    from deco_tools.cli import main

    os.chdir(request["cwd"])
    saved = os.dup(1), os.dup(2)
    with open(request["out"], "wb") as out, open(request["err"], "wb") as err:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(out.fileno(), 1)
        os.dup2(err.fileno(), 2)
        escaped = None
        try:
            rc = main(request["argv"])
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            if not isinstance(exc.code, int) and exc.code is not None:
                print(exc.code, file=sys.stderr)
        except BaseException:  # noqa: BLE001 - a traceback the user would see is the finding
            rc = 1
            escaped = traceback.format_exc()
            sys.stderr.write(escaped)
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
    return {"rc": rc, "escaped": escaped}


def serve(fd_in: int, fd_out: int) -> None:
    import deco_tools.cli  # noqa: F401 - imported once, before the first case

    with os.fdopen(fd_in, "r") as requests, os.fdopen(fd_out, "w") as answers:
        answers.write("{}\n")
        answers.flush()
        for line in requests:
            answers.write(json.dumps(run_one(json.loads(line))) + "\n")
            answers.flush()


if __name__ == "__main__":
    serve(int(sys.argv[1]), int(sys.argv[2]))
