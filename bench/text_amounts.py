"""Does the frozen text encoder keep apart captions that differ only in an amount?

    python bench/text_amounts.py [--size small] [--tag TAG]

The priors miss the amounts and counts the captions state far more often than the sides and
kinds (`bench/attribute_breakdown.py`). One possible cause sits before the prior: the frozen
MiniLM states of "kicks twice" and "kicks three times" may be too close to tell apart. For
every test caption of the built-in corpus that holds a word of a family, the word is swapped
for another of the same family (a count for another count, a speed adverb for another, left
for right) and the caption's MiniLM states are compared with its variant's:
- pooled: 1 - cosine of the pooled sentence vectors;
- tokens: the distance the cross-attention sees, the mean over the caption's token states of
  the distance to the nearest token state of the variant, over the same for two unrelated
  test captions (1: as far apart as two different captions, 0: no change).
Families whose swaps move the states as little as the left/right swap (a side the priors get
right) do not point at the encoder. Writes bench/results/text_amounts[_<tag>].{json,md}.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from bench.common import RESULTS, write_result  # noqa: E402

# family -> word -> its swap (each a whole word, matched case-insensitively)
FAMILIES = {
    "repetition count": {"once": "twice", "twice": "three times", "three times": "twice",
                         "four times": "twice", "two times": "four times"},
    "number": {"two": "four", "three": "five", "four": "two", "five": "three", "six": "eight",
               "seven": "three", "eight": "four", "ten": "four"},
    "speed adverb": {"slowly": "quickly", "quickly": "slowly", "briskly": "slowly",
                     "steadily": "quickly", "fast": "slowly"},
    "side": {"left": "right", "right": "left"},
}


def swap_first(caption: str, table: dict[str, str]) -> str | None:
    """The caption with its first word (or phrase) of `table` swapped; None without one."""
    pattern = re.compile(r"\b(" + "|".join(sorted(map(re.escape, table), key=len,
                                                     reverse=True)) + r")\b", re.IGNORECASE)
    found = pattern.search(caption)
    if found is None:
        return None
    word = found.group(0)
    swap = table[word.lower()]
    swap = swap.capitalize() if word[0].isupper() else swap
    return caption[:found.start()] + swap + caption[found.end():]


def token_distance(a, b) -> float:
    """Mean over a's real token states of the distance to b's nearest real token state."""
    import torch

    ta, tb = a.tokens[0][a.mask[0]], b.tokens[0][b.mask[0]]
    return float(torch.cdist(ta[None], tb[None])[0].min(1).values.mean())


def measure(captions: list[str], encoder, seed: int = 0) -> dict:
    """Per family: swaps found and their pooled / token distances (mean, 95% half-width); and
    the token distance between unrelated captions that scales the token column."""
    rng = np.random.default_rng(seed)
    encode = {}

    def state(text):
        if text not in encode:
            encode[text] = encoder.encode([text])
        return encode[text]

    pairs = rng.integers(0, len(captions), (200, 2))
    unrelated = float(np.mean([token_distance(state(captions[i]), state(captions[j]))
                               for i, j in pairs if captions[i] != captions[j]]))
    out = {"unrelated_token_distance": unrelated, "families": {}}
    for family, table in FAMILIES.items():
        pooled, tokens, examples = [], [], []
        for caption in captions:
            variant = swap_first(caption, table)
            if variant is None:
                continue
            a, b = state(caption), state(variant)
            pooled.append(1.0 - float((a.pooled[0] * b.pooled[0]).sum()))
            tokens.append(token_distance(a, b) / unrelated)
            if len(examples) < 3:
                examples.append([caption, variant])
        out["families"][family] = {"swaps": len(pooled), "pooled": cell(pooled),
                                   "tokens": cell(tokens), "examples": examples}
    return out


def cell(values: list[float]) -> dict:
    x = np.asarray(values, float)
    half = 1.96 * x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else float("nan")
    return {"mean": float(x.mean()) if len(x) else float("nan"), "half_width": float(half)}


def markdown(result: dict) -> str:
    lines = [f"# Caption swaps through the frozen text encoder ({result['encoder']}, "
             f"{result['captions']} test captions of builtin-{result['size']})", "",
             "pooled: 1 - cosine of the sentence vectors. tokens: mean distance from each "
             "token state to the variant's nearest one, over the same between unrelated "
             f"captions ({result['unrelated_token_distance']:.3f}).", "",
             "| family | swaps | pooled | tokens | example |", "|---|---|---|---|---|"]
    for family, r in result["families"].items():
        example = " -> ".join(f"'{t}'" for t in r["examples"][0]) if r["examples"] else "-"
        lines.append(f"| {family} | {r['swaps']} | {r['pooled']['mean']:.4f} ± "
                     f"{r['pooled']['half_width']:.4f} | {r['tokens']['mean']:.3f} ± "
                     f"{r['tokens']['half_width']:.3f} | {example} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python bench/text_amounts.py", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", default="small")
    parser.add_argument("--tag", help="added to the result's name")
    args = parser.parse_args(argv if argv is not None else [])

    from mogeflow.data import load_dataset
    from mogeflow.text import MiniLMTextEncoder

    dataset = load_dataset("builtin", size=args.size)
    captions = sorted({c.text for s in dataset.split("test") for c in s.captions})
    encoder = MiniLMTextEncoder()
    result = {"size": args.size, "captions": len(captions), "encoder": "MiniLM",
              "encoder_fingerprint": encoder.fingerprint[:12], **measure(captions, encoder)}
    name = "text_amounts" + (f"_{args.tag}" if args.tag else "")
    write_result(name, result)
    (RESULTS / f"{name}.md").write_text(markdown(result))


if __name__ == "__main__":
    main(sys.argv[1:])
