"""The built-in procedural motion corpus: realistic human actions with measurable captions.

    from data_prep.builtin import build_corpus
    build_corpus("corpus/", size="small", seed=0)     # python -m data_prep.builtin corpus/

`CORPUS` is what `mogeflow.load_dataset("builtin")` runs on first use: pyproject.toml declares
it under the entry-point group `mogeflow.corpora`. See `data_prep.builtin.corpus` for the
folder layout, `program` for the actions and their parameters, `motions` and `body` for how
the motion is made, `phrases` for the captions.
"""

from data_prep.builtin.corpus import GENERATOR_VERSION, SIZES, build_corpus
from mogeflow.data.corpora import CorpusBuilder

CORPUS = CorpusBuilder(name="builtin", build=build_corpus, version=GENERATOR_VERSION)

__all__ = ["CORPUS", "GENERATOR_VERSION", "SIZES", "build_corpus"]
