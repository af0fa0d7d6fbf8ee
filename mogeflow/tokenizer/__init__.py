"""The part-wise motion tokenizer: joint groups, PartVQ / ResidualVQ, training, freezing.

Most callers need only `FrozenTokenizer.load(dir)` (encode / embed / project / decode on raw
features) and, to make one, `train_tokenizer(dataset, train_preset("cpu"), out_dir)`.
"""

from mogeflow.tokenizer.config import PRESETS, TokenizerConfig, TrainConfig, train_preset
from mogeflow.tokenizer.frozen import PAD_CODE, CodeExport, FrozenTokenizer, load_codes
from mogeflow.tokenizer.outputs import QuantizerOutput, TokenizerOutput
from mogeflow.tokenizer.partition import Partition, discover_partition, paper_partition
from mogeflow.tokenizer.partvq import PartVQ
from mogeflow.tokenizer.residual_vq import ResidualVQ

__all__ = [
    "PAD_CODE", "PRESETS", "CodeExport", "FrozenTokenizer", "PartVQ", "Partition",
    "QuantizerOutput", "ResidualVQ", "TokenizerConfig", "TokenizerOutput", "TrainConfig",
    "discover_partition", "load_codes", "paper_partition", "train_preset",
]
