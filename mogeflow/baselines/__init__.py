"""Baselines for the paper's Table 5 comparison, scored through the same `generate_fn` path.

- `masked`: the categorical prior, a MoMask-style masked transformer over the same frozen
  PartVQ codes (`train_masked`, `MaskedPriorPipeline`); its network in `masked_model`, the
  cosine schedule and iterative decoding in `masking`;
- `rvq_flow`: the MoGeFlow prior over a generic ResidualVQ, projected layer by layer on the
  residual (`rvq_flow_pipeline`).
"""
