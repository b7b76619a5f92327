"""Set-up time from nothing and the no-op re-run time (issue 2 benchmark).

Clones the repository into a temporary directory, runs ``scripts/setup`` there with no venv
(the from-nothing case; the pip download cache of this machine may help, as it would on a CI
runner with a cache) and then again with nothing to do. Prints both and their ratio.
Usage: ``python bench/setup_time.py [--keep]``.
"""
import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def timed(cmd, cwd) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=cwd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--keep", action="store_true", help="keep the temporary clone")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="mobi-setup-bench-"))
    try:
        subprocess.run(["git", "clone", "-q", str(ROOT), str(tmp / "repo")], check=True)
        print(f"clone at {tmp / 'repo'}; running scripts/setup from nothing ...", flush=True)
        fresh = timed(["scripts/setup"], tmp / "repo")
        noop = timed(["scripts/setup"], tmp / "repo")
        print(f"setup from nothing : {fresh:8.1f} s")
        print(f"no-op re-run       : {noop:8.2f} s")
        print(f"ratio no-op/fresh  : {noop / fresh:8.4f}  ({fresh / noop:.0f}x faster)")
    finally:
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
