"""Evaluation: the standard text-motion evaluator, metrics with confidence intervals, and
attribute checks measured from joint positions.

- `mogeflow.eval.train_evaluator`: `load_evaluator(dataset)` (the dataset's frozen evaluator,
  trained on first use and cached), `evaluator_for(dataset, "builtin")` (the shipped one on
  the corpus it was trained on, else the dataset's own), `train_evaluator`, and the script
  ``python -m mogeflow.eval.train_evaluator``.
- `mogeflow.eval.evaluator`: `TextMotionEvaluator`, `EvaluatorConfig`,
  `load_official_evaluator` (published T2M / KIT checkpoints).
- `mogeflow.eval.protocol`: `evaluate(generate_fn, dataset, split="test", repeats=20, seed=0)`
  (R-Precision, FID, MM-Dist, Diversity, MultiModality and smoothness with a real-motion row),
  `Reconstruction` / `tokenizer_reconstruction` for models that rebuild given motions.
- `mogeflow.eval.metrics`: the metric functions on embeddings.
- `mogeflow.eval.smoothness`: facing jitter (raw against ~1 s averaged yaw travel) and joint
  jerk of feature clips.
- `mogeflow.eval.attributes`: `attribute_report`, `dataset_attribute_report`.
- `mogeflow.eval.words`: GloVe word vectors and the 15-class POS one-hot.
- `mogeflow.eval.sweep`: `sampling_sweep` over (steps, guidance, terminal), `motion_statistics`.
- `mogeflow.eval.training_hook`: `evaluation_hook`, quick R@3 / FID during `train_flow`.
- `mogeflow.eval.seams`: `seam_spike`, how visible an edit's seams are.

Nothing is imported here, so ``python -m mogeflow.eval.train_evaluator`` runs the module
once (importing it from the package first would make runpy warn).
"""
