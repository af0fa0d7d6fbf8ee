"""Datasets: HumanML3D / KIT-ML folders, the built-in corpus, splits, windows, batches.

    ds = load_dataset("builtin", size="tiny")          # or load_dataset("/data/HumanML3D")
    print(ds.card())
    train = ds.split("train")                          # list[MotionSample], length-filtered
    windows = WindowDataset(ds, "train")               # 64-frame tokenizer windows
    pairs = TextMotionDataset(ds, "train", seed=0)     # caption + normalised motion
    loader = DataLoader(pairs, batch_size=64, shuffle=True, collate_fn=collate_padded)
"""

from mogeflow.data.captions import Caption, parse_caption_line, read_captions
from mogeflow.data.card import DatasetCard, SplitSummary
from mogeflow.data.clip_table import ClipTable
from mogeflow.data.collate import collate_padded
from mogeflow.data.dataset import MotionDataset
from mogeflow.data.folder import DatasetFolder
from mogeflow.data.lengths import MAX_MOTION_FRAMES, LengthPolicy, unit_crop
from mogeflow.data.loading import builtin_folder, ensure_builtin, load_dataset
from mogeflow.data.problems import DataWarning, Skipped
from mogeflow.data.samples import MotionSample
from mogeflow.data.statistics import feature_statistics, write_statistics
from mogeflow.data.text_motion import TextMotionDataset
from mogeflow.data.windows import TOKENIZER_WINDOW, WindowDataset
from mogeflow.motion.features import Normalizer, tokenizer_std

__all__ = [
    "MAX_MOTION_FRAMES", "TOKENIZER_WINDOW", "Caption", "ClipTable", "DataWarning",
    "DatasetCard", "DatasetFolder", "LengthPolicy", "MotionDataset", "MotionSample",
    "Normalizer", "Skipped", "SplitSummary", "TextMotionDataset", "WindowDataset",
    "builtin_folder", "collate_padded", "ensure_builtin", "feature_statistics", "load_dataset",
    "parse_caption_line", "read_captions", "tokenizer_std", "unit_crop", "write_statistics",
]
