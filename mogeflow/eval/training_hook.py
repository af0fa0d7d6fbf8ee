"""The frozen evaluator during flow training: a `train_flow(evaluate=...)` hook."""

from __future__ import annotations

from mogeflow.eval.protocol import evaluate
from mogeflow.flow.codespace import CodeSpace
from mogeflow.flow.prior import FlowPrior, PriorInfo
from mogeflow.pipeline import MoGeFlowPipeline
from mogeflow.text.encoders import TextEncoder


def evaluation_hook(tokenizer, text_encoder: TextEncoder, dataset, evaluator, *,
                    split: str = "val", steps: int = 10, guidance: float = 4.0, seed: int = 0):
    """A `train_flow(evaluate=...)` hook: quick R@3 and FID of the EMA prior on `split` with the
    frozen evaluator (one repeat, no MultiModality); the loop records them as `val_R@3` /
    `val_FID`."""

    def hook(prior: FlowPrior, space: CodeSpace, step: int) -> dict[str, float]:
        info = PriorInfo(field=prior.field.config, text=text_encoder.config,
                         tokenizer_fingerprint=tokenizer.fingerprint,
                         text_fingerprint=text_encoder.fingerprint, fingerprint="", train={})
        pipe = MoGeFlowPipeline(prior, space, tokenizer, text_encoder, info)
        result = evaluate(lambda c, lengths, s: pipe.generate_fn(c, lengths, s, steps=steps,
                                                                 guidance=guidance),
                          dataset, split=split, repeats=1, seed=seed, evaluator=evaluator,
                          name="prior", mm_prompts=0, include_real=False, progress=False)
        summary = result.summary()["prior"]
        return {"R@3": summary["R@3"].mean, "FID": summary["FID"].mean}

    return hook
