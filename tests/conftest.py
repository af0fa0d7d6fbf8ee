"""Shared test helpers: the read-only real-data fixtures in ../shared/fixtures."""

from __future__ import annotations

import os
from pathlib import Path

# Test models are tiny: a second thread buys nothing and, on a loaded machine, OpenMP
# oversubscription made one tokenizer step 15x slower. Set before torch is imported, so
# notebook kernels started by the chain test inherit it too.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# Property tests draw the same examples on every run unless asked otherwise: "ci" (the
# default) is derandomised, so a test cannot fail by chance; `make test-properties` selects
# "properties", which draws new examples each run and many more of them.
settings.register_profile("ci", derandomize=True, database=None, deadline=None,
                          max_examples=15, print_blob=True)
settings.register_profile("properties", derandomize=False, deadline=None, max_examples=500,
                          print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(os.environ.get("MOGEFLOW_FIXTURES", ROOT.parent / "shared" / "fixtures"))


def fixture_path(relative: str) -> Path:
    """Path of a file under ../shared/fixtures.

    Skips the test when the fixtures folder is absent (a checkout outside this workplace);
    fails when the folder is present but the file is missing, since that is a broken setup.
    """
    if not FIXTURES.is_dir():
        pytest.skip(f"real-data fixtures not found at {FIXTURES} (set MOGEFLOW_FIXTURES)")
    path = FIXTURES / relative
    if not path.exists():
        pytest.fail(f"fixture {relative} is missing from {FIXTURES}")
    return path


def pytest_configure(config):
    config.addinivalue_line("markers", "notebooks: runs the notebook chain (ordered last)")


def pytest_collection_modifyitems(session, config, items):
    """Unit tests first, then the notebook chain: `make test` reads in that order."""
    items.sort(key=lambda item: item.get_closest_marker("notebooks") is not None)


@pytest.fixture(scope="session")
def builtin_tiny(tmp_path_factory):
    """The built-in `tiny` corpus (with the real subset when fixtures exist), built once."""
    from mogeflow.data import load_dataset

    root = tmp_path_factory.mktemp("builtin_tiny")
    return load_dataset("builtin", size="tiny", seed=0, root=root / "data", progress=False)


@pytest.fixture(scope="session")
def tiny_tokenizer(builtin_tiny, tmp_path_factory):
    """A PartVQ trained briefly (80 steps of the tiny preset) on the built-in tiny corpus."""
    from mogeflow.tokenizer.config import train_preset
    from mogeflow.tokenizer.train import train_tokenizer

    out = tmp_path_factory.mktemp("tiny_tokenizer")
    config = train_preset("tiny", steps=80, val_every=80, checkpoint_every=80)
    return train_tokenizer(builtin_tiny, config, out, progress=False).tokenizer


@pytest.fixture(scope="session")
def tiny_chain(tmp_path_factory):
    """The whole notebook chain run once with the tiny preset (a `ChainResult`); the chain
    tests and the run-report tests read its folder."""
    from mogeflow.pipeline_runner import run_chain

    return run_chain("tiny", tmp_path_factory.mktemp("chain"), progress=False)


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory):
    """Keep the suite's dataset/split/caption caches out of the user's ~/.cache/mogeflow."""
    if "MOGEFLOW_CACHE" not in os.environ:
        os.environ["MOGEFLOW_CACHE"] = str(tmp_path_factory.mktemp("mogeflow_cache"))
    yield


@pytest.fixture(scope="module")
def one_torch_thread():
    """Torch on one thread for a whole module (`pytestmark = usefixtures(...)`): tiny ops on a
    shared 2-core machine spend more on thread hand-offs than on the maths."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(autouse=True)
def _fixed_global_seeds():
    """Every test starts from the same global RNG states, so a test that draws from them
    without its own generator still sees the same numbers on every run."""
    import random

    import numpy as np
    import torch

    random.seed(0)
    np.random.seed(0)
    torch.manual_seed(0)
