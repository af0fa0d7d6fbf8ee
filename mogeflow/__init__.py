"""mogeflow: text-to-motion generation by flowing through frozen PartVQ codebook geometry."""

__version__ = "0.1.0"
