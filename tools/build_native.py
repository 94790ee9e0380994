"""Builds the plant's compiled sub-step (sim_plant/native/substep.cpp) for this environment's
Pinocchio, once: `make setup` runs it. Pinocchio's headers take g++ one to two and a half
minutes on a 2-core machine. A failed build is not fatal: the plant then integrates in numpy
(the same scheme, slower) and says so.

    tools/build_native.py            build unless the library for this source is there
    tools/build_native.py --force    build again
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_plant import native_build as native  # noqa: E402  (no numpy, no Pinocchio: a fast check)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--force", action="store_true", help="build even if the library is there")
    args = parser.parse_args(argv)
    target = native.library_path()
    if target.is_file() and not args.force:
        print(f"compiled sub-step: {target} is built")
        return 0
    if shutil.which("g++") is None:
        print("compiled sub-step: g++ not found; the plant integrates in numpy", file=sys.stderr)
        return 0
    eigen = native.cmeel_prefix() / "include" / "eigen3" / "Eigen" / "Core"
    if not eigen.is_file():
        print(f"compiled sub-step: no Eigen headers at {eigen} (cmeel-eigen, requirements.txt); "
              "the plant integrates in numpy", file=sys.stderr)
        return 0
    target.parent.mkdir(parents=True, exist_ok=True)
    print(f"compiled sub-step: compiling {native.SOURCE.name} against Pinocchio's headers "
          "(1-3 minutes, once) ...", flush=True)
    start = time.monotonic()
    with tempfile.TemporaryDirectory(dir=target.parent) as scratch:
        partial = Path(scratch) / target.name
        result = subprocess.run(native.compile_command(partial), capture_output=True, text=True)
        if result.returncode != 0:
            print(f"compiled sub-step: g++ failed (rc {result.returncode}); the plant integrates in "
                  f"numpy. Its last lines:\n{result.stderr[-3000:]}", file=sys.stderr)
            return 0
        os.replace(partial, target)  # whole or not at all: a reader never loads half a file
    for stale in target.parent.glob("substep-*.so"):
        if stale != target:
            stale.unlink()
    print(f"compiled sub-step: {target} in {time.monotonic() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
