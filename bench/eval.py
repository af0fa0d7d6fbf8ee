"""Speed of the evaluation protocol's scoring: 4,000 (caption, motion) pairs, < 30 s on 2 cores.

Scoring = embedding the captions and motions with the evaluator plus R-Precision, MM-Dist, FID
and Diversity on the embeddings, as one repeat of `mogeflow.eval.protocol.evaluate` does for a
row. The evaluator has the default trained-here sizes (`EvaluatorTrainConfig().model`);
weights do not change the cost, so it is freshly initialised. Motions are 40..196 frames of
HumanML3D-shaped features.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from bench.common import write_result
from mogeflow.eval.evaluator import TextMotionEvaluator
from mogeflow.eval.metrics import gaussian_stats
from mogeflow.eval.protocol import score_embeddings
from mogeflow.eval.train_evaluator import EvaluatorTrainConfig
from mogeflow.eval.words import WordVectors

PAIRS = 4000
TARGET_SECONDS = 30.0
CAPTION = "a/DET person/NOUN walk/VERB forward/ADV and/OTHER wave/VERB the/DET left/ADJ hand/NOUN"


def score_once(evaluator: TextMotionEvaluator, tokens, motions, reference) -> float:
    start = time.perf_counter()
    text_emb = evaluator.encode_texts(tokens)
    motion_emb = evaluator.encode_motions(motions)
    score_embeddings(text_emb, motion_emb, reference, seed=0)
    return time.perf_counter() - start


def main() -> None:
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    config = EvaluatorTrainConfig().model
    evaluator = TextMotionEvaluator(config, WordVectors.glove_6b_50d(), np.zeros(263),
                                    np.ones(263), dataset_fingerprint="bench").freeze()
    lengths = rng.integers(40, 197, PAIRS)
    motions = [rng.normal(size=(int(n), 263)).astype(np.float32) for n in lengths]
    words = CAPTION.split()
    tokens = [words[: int(k)] for k in rng.integers(4, len(words) + 1, PAIRS)]
    reference = gaussian_stats(rng.normal(size=(PAIRS, config.embed_dim)))
    results = {}
    for threads in (2, 1):
        torch.set_num_threads(threads)
        score_once(evaluator, tokens[:256], motions[:256], reference)  # warm-up
        results[f"threads_{threads}"] = {"seconds": min(score_once(evaluator, tokens, motions,
                                                                   reference) for _ in range(2))}
    # On the shared machine intra-op threads fight other processes, so the best setting counts.
    seconds = min(r["seconds"] for r in results.values())
    write_result("eval", {
        "pairs": PAIRS, "frames": int(lengths.sum()),
        "evaluator": {k: getattr(config, k) for k in ("movement_hidden", "movement_latent",
                                                      "text_hidden", "motion_hidden",
                                                      "embed_dim", "word_dim")},
        "scoring": results, "best_seconds": seconds, "target_seconds": TARGET_SECONDS,
        "meets_target": seconds < TARGET_SECONDS,
        "motions_per_second": PAIRS / seconds,
    })


if __name__ == "__main__":
    main()
