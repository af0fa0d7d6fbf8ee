"""How many package files the walk from a prompt to a picture passes through.

    python bench/walk.py --prior PRIOR_DIR [--out walk.gif]

With the pipeline module imported, loads a trained prior folder (it records its tokenizer),
samples one prompt and writes a GIF, tracing which `mogeflow/` files run: `called` are the
files where a function runs outside any import (what a reader follows from text to noise to
ODE to projection to decoder to joints to picture); `imported` are the files whose module code
runs on the way (imports made on use). Writes bench/results/walk.json.
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
import tempfile
import threading
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
PACKAGE = str(ROOT / "mogeflow")


def traced_walk(prior: str, prompt: str, out: Path) -> tuple[set[str], set[str]]:
    """(files with a called function, files whose module code ran) under mogeflow/."""
    from mogeflow.pipeline import MoGeFlowPipeline

    called, imported, importing = set(), set(), [0]

    def tracer(frame, event, arg):
        code = frame.f_code
        if code.co_name == "<module>":
            importing[0] += {"call": 1, "return": -1}.get(event, 0)
            if event == "call" and code.co_filename.startswith(PACKAGE):
                imported.add(str(Path(code.co_filename).relative_to(ROOT)))
        elif (event == "call" and not importing[0] and code.co_filename.startswith(PACKAGE)
              and code.co_flags & inspect.CO_OPTIMIZED):  # a function, not a class body
            called.add(str(Path(code.co_filename).relative_to(ROOT)))
        return None

    sys.setprofile(tracer)
    threading.setprofile(tracer)
    try:
        pipe = MoGeFlowPipeline.from_pretrained(prior)
        motion = pipe([prompt], seed=0)[0]
        motion.to_gif(out)
    finally:
        sys.setprofile(None)
        threading.setprofile(None)
    return called, imported


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python bench/walk.py")
    parser.add_argument("--prior", default="builtin",
                        help="a trained prior folder (default: the pretrained builtin one)")
    parser.add_argument("--prompt", default="a person walks forward and waves")
    parser.add_argument("--out", default=None, help="the GIF (default: a temporary file)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or Path(tmp) / "walk.gif")
        called, files = traced_walk(args.prior, args.prompt, out)
    result = {"prompt": args.prompt, "called": len(called), "imported_on_use": len(files),
              "called_files": sorted(called), "imported_files": sorted(files)}
    (ROOT / "bench" / "results" / "walk.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"{len(called)} files with a called function; {len(files)} imported on use")
    for f in sorted(called):
        print("  ", f)


if __name__ == "__main__":
    main(sys.argv[1:])
