"""Time from a fresh clone to the first rendered motion, with the pretrained pipeline.

    python -m bench first_motion

Clones this repository's HEAD into a temporary folder and runs, there, the one command a new
user runs after `make venv` (this checkout's virtual environment stands in for it):
`mogeflow sample "a person jumps twice" --out jump.gif`. Times the clone and the command (cold:
the first run; warm: a second run of the same command), and writes
bench/results/first_motion.json with the machine's load, since a busy machine slows both.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import write_result  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PROMPT = "a person jumps twice"


def _timed(command: list[str], cwd: Path, env: dict) -> tuple[float, str]:
    start = time.perf_counter()
    done = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, check=False)
    seconds = time.perf_counter() - start
    if done.returncode:
        raise RuntimeError(f"{' '.join(command)} failed ({done.returncode}):\n{done.stderr}")
    return seconds, done.stdout.strip()


def main(argv: list[str] | None = None) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        clone = Path(tmp) / "mogeflow"
        began = time.perf_counter()
        subprocess.run(["git", "clone", "--quiet", "--no-hardlinks", str(ROOT), str(clone)],
                       check=True)
        clone_seconds = time.perf_counter() - began
        env = {**os.environ, "PYTHONPATH": str(clone)}  # the clone's package, not this one
        sample = [sys.executable, "-m", "mogeflow.cli", "sample", PROMPT, "--out", "jump.gif"]
        load = os.getloadavg()
        cold, printed = _timed(sample, clone, env)
        warm, _ = _timed(sample, clone, env)
        rendered = (clone / "jump.gif").stat().st_size
    result = {"command": f'mogeflow sample "{PROMPT}" --out jump.gif',
              "clone_seconds": round(clone_seconds, 2), "first_motion_seconds": round(cold, 2),
              "second_run_seconds": round(warm, 2),
              "clone_to_first_motion_seconds": round(clone_seconds + cold, 2),
              "gif_bytes": rendered, "printed": printed, "load_average_1_5_15": load}
    write_result("first_motion", result)


if __name__ == "__main__":
    main(sys.argv[1:])
