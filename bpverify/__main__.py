"""The `bpverify` command (and ``python -m bpverify``): `bpverify.cli.main` with string hashing pinned.

Python salts the hashes of strings per process, so a set of strings, or of events (whose hashes hash their
names), iterates in a different order in each process. A b-thread that lets that order matter would be
compiled to different tables, and get a different verdict, in each check. The command therefore runs with
``PYTHONHASHSEED=0``: when it is started without it, it starts itself again with it (before importing more
than this file), so every check, run and experiment of a model explores the same program. The compile cache
keys its entries by the hash seed too (`bpverify.cache`). docs/COMPILER.md, "Sources of nondeterminism".
"""

from __future__ import annotations

import os
import subprocess
import sys

HASH_SEED = "0"


def run() -> int:
    """Run the command line in a process whose string hashing is pinned to `HASH_SEED`."""
    if os.environ.get("PYTHONHASHSEED") != HASH_SEED:
        env = {**os.environ, "PYTHONHASHSEED": HASH_SEED}
        argv = list(getattr(sys, "orig_argv", [])) or [sys.executable, "-m", "bpverify", *sys.argv[1:]]
        if os.name == "posix":
            sys.stdout.flush()
            sys.stderr.flush()
            os.execve(sys.executable, [sys.executable, *argv[1:]], env)
        return subprocess.call([sys.executable, *argv[1:]], env=env)
    from .cli import main

    return main()


if __name__ == "__main__":
    raise SystemExit(run())
