"""Evaluation: the standard text-motion evaluator, metrics with confidence intervals, and
attribute checks measured from joint positions."""
