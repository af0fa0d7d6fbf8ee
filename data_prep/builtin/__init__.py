"""The built-in procedural motion corpus: realistic human actions with measurable captions.

    from data_prep.builtin import build_corpus
    build_corpus("corpus/", size="small", seed=0)     # python -m data_prep.builtin corpus/

See `data_prep.builtin.corpus` for the folder layout, `program` for the actions and their
parameters, `motions` and `body` for how the motion is made, `phrases` for the captions.
"""

from data_prep.builtin.corpus import GENERATOR_VERSION, SIZES, build_corpus

__all__ = ["GENERATOR_VERSION", "SIZES", "build_corpus"]
