"""The part-wise motion tokenizer: joint groups, PartVQ / ResidualVQ, training, freezing."""
