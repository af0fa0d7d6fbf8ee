"""The MoGeFlow prior: text-conditioned rectified flow in frozen codebook space (paper sec. 3).

One concept per module, joined by one contract, `model(x, t, **conditions)`:

- `model`: the vector field `FlowField` (AdaLN-Zero transformer, presets tiny/cpu/S/B/M/L);
- `path`: `RectifiedPath` -> `PathSample(x_0, x_1, t, x_t, dx_t)`;
- `solvers`: Euler / Heun / midpoint on [0, 1], `integrate(velocity, x_0, steps=, solver=)`;
- `guidance`: `GuidedVelocity`, classifier-free guidance v_u + s (v_c - v_u) in one forward;
- `codespace`: `CodeSpace`, per-group/dim codebook normalisation and nearest-code projection;
- `length`: the text-conditioned length predictor (40..196 frames on HumanML3D, 24..196 on
  KIT-ML, multiples of 4);
- `prior`: `FlowPrior` (field + length predictor), `save_prior` / `load_prior`;
- `train`: `train_flow`, `FlowTrainConfig`, `CodeCaptionSet` (and `python -m mogeflow.flow.train`);
- `sample`: seeded noise, the guided ODE and the `nearest` / `continuous` terminals;
- `edit`: the replacement field (kept regions on the source's path) and the edit spans;
- `compose`: timelines of (prompt, seconds) rows planned as windows of the editing ODE.

`mogeflow.pipeline.MoGeFlowPipeline` puts them together with the tokenizer and text encoder.
"""
