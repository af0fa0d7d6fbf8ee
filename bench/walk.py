"""How many package files the walk from a prompt to a picture passes through.

    python bench/walk.py --prior PRIOR_DIR [--out walk.gif]

With the pipeline module imported, loads a trained prior folder (it records its tokenizer),
then samples one prompt and writes a GIF, tracing which `mogeflow/` files run in each of the
two walks: loading (folder -> pipeline) and prompt -> picture (what a reader follows from text
to noise to ODE to projection to decoder to joints to picture). `called` are the files where a
function runs outside any import; `imported_on_use` the files whose module code runs on the way.
Writes bench/results/walk.json.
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


class FileTrace:
    """Which `mogeflow/` files run while it is active: `called` holds the files where a
    function runs outside any import, `imported` the files whose module code runs."""

    def __init__(self) -> None:
        self.called: set[str] = set()
        self.imported: set[str] = set()
        self._importing = 0

    def _tracer(self, frame, event, arg):
        code = frame.f_code
        if code.co_name == "<module>":
            self._importing += {"call": 1, "return": -1}.get(event, 0)
            if event == "call" and code.co_filename.startswith(PACKAGE):
                self.imported.add(str(Path(code.co_filename).relative_to(ROOT)))
        elif (event == "call" and not self._importing and code.co_filename.startswith(PACKAGE)
              and code.co_flags & inspect.CO_OPTIMIZED):  # a function, not a class body
            self.called.add(str(Path(code.co_filename).relative_to(ROOT)))
        return None

    def __enter__(self) -> FileTrace:
        sys.setprofile(self._tracer)
        threading.setprofile(self._tracer)
        return self

    def __exit__(self, *exc) -> None:
        sys.setprofile(None)
        threading.setprofile(None)


def traced_walk(prior: str, prompt: str, out: Path) -> dict[str, FileTrace]:
    """The files of the two walks: "load" (a folder to a pipeline: reading, checking the
    fingerprints and configs) and "prompt_to_picture" (a loaded pipeline's call on one prompt,
    then the GIF: text, noise, ODE, projection, decoder, joints, picture)."""
    from mogeflow.pipeline import MoGeFlowPipeline

    with FileTrace() as load:
        pipe = MoGeFlowPipeline.from_pretrained(prior)
    with FileTrace() as walk:
        motion = pipe([prompt], seed=0)[0]
        motion.to_gif(out)
    return {"load": load, "prompt_to_picture": walk}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python bench/walk.py")
    parser.add_argument("--prior", default="builtin",
                        help="a trained prior folder (default: the pretrained builtin one)")
    parser.add_argument("--prompt", default="a person walks forward and waves")
    parser.add_argument("--out", default=None, help="the GIF (default: a temporary file)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or Path(tmp) / "walk.gif")
        traces = traced_walk(args.prior, args.prompt, out)
    both = set().union(*(t.called for t in traces.values()))
    result = {"prompt": args.prompt,
              **{name: {"called": len(t.called), "called_files": sorted(t.called),
                        "imported_on_use": sorted(t.imported)} for name, t in traces.items()},
              "load_and_walk_called": len(both)}
    (ROOT / "bench" / "results" / "walk.json").write_text(json.dumps(result, indent=2) + "\n")
    for name, t in traces.items():
        print(f"{name}: {len(t.called)} files with a called function")
        for f in sorted(t.called):
            print("  ", f)
    print(f"both walks together: {len(both)} files")


if __name__ == "__main__":
    main(sys.argv[1:])
