"""Make bags/<name>: the reference bag of the paper experiment, as `nbc run` records it.

    .venv/bin/python tools/make_reference_bag.py [--name paper_neural_lockstep] [--out bags]

Runs the paper experiment over ROS 2 (lockstep, neural controllers, every node its own
process), takes the bag `nbc run` recorded (every topic of the run) and the live
metrics.json, and stores them as bags/<name>/ (data file renamed <name>_0.mcap, the name
`ros2 bag reindex` expects) and bags/<name>.metrics.json.
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--name", default="paper_neural_lockstep")
    parser.add_argument("--out", type=Path, default=ROOT / "bags")
    args = parser.parse_args()
    target = args.out / args.name
    if target.exists():
        print(f"{target} exists: remove it first", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        subprocess.run([sys.executable, "-m", "neural_block_control", "run", "--experiment", "paper",
                        "--controller", "neural", "--mode", "lockstep", "--out", str(run)], check=True)
        bag = run / "bag"
        (bag / "bag_0.mcap").rename(bag / f"{args.name}_0.mcap")
        metadata = (bag / "metadata.yaml").read_text()
        (bag / "metadata.yaml").write_text(metadata.replace("bag_0.mcap", f"{args.name}_0.mcap"))
        shutil.move(str(bag), target)
        shutil.copy(run / "metrics.json", args.out / f"{args.name}.metrics.json")
    print(f"wrote {target} and {args.out / (args.name + '.metrics.json')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
