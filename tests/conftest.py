import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

# One compile cache (and record of checks) for the whole session, never the user's: repeated compiles hit.
if "BPVERIFY_CACHE" not in os.environ:
    os.environ["BPVERIFY_CACHE"] = tempfile.mkdtemp(prefix="bpverify-tests-")
    atexit.register(shutil.rmtree, os.environ["BPVERIFY_CACHE"], True)
