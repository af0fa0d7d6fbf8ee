"""Evaluation: the standard text-motion evaluator, metrics with confidence intervals, and
attribute checks measured from joint positions.

- `load_evaluator(dataset)`: the dataset's frozen evaluator (trained on first use, cached);
  `load_official_evaluator` (published T2M / KIT checkpoints). Training itself:
  `mogeflow.eval.train_evaluator.train_evaluator` (the module is also the script
  ``python -m mogeflow.eval.train_evaluator``, so the function is not re-exported here).
- `evaluate(generate_fn, dataset, split="test", repeats=20, seed=0)`: the repeated protocol
  (R-Precision, FID, MM-Dist, Diversity, MultiModality) with a real-motion row;
  `Reconstruction` / `tokenizer_reconstruction` score models that rebuild given motions.
- `metrics`: the metric functions on embeddings.
- `attribute_report`, `dataset_attribute_report`: ground-truth attribute checks.
"""

from mogeflow.eval import metrics
from mogeflow.eval.attributes import AttributeReport, attribute_report, dataset_attribute_report
from mogeflow.eval.evaluator import EvaluatorConfig, TextMotionEvaluator, load_official_evaluator
from mogeflow.eval.protocol import (
    EvaluationResult,
    GenerateFn,
    Reconstruction,
    evaluate,
    tokenizer_reconstruction,
)
from mogeflow.eval.train_evaluator import EvaluatorTrainConfig, load_evaluator
from mogeflow.eval.words import POS_CLASSES, WordVectors

__all__ = [
    "POS_CLASSES", "AttributeReport", "EvaluationResult", "EvaluatorConfig",
    "EvaluatorTrainConfig", "GenerateFn", "Reconstruction", "TextMotionEvaluator", "WordVectors",
    "attribute_report", "dataset_attribute_report", "evaluate", "load_evaluator",
    "load_official_evaluator", "metrics", "tokenizer_reconstruction",
]
