"""Generated corpora: the builders `load_dataset(NAME)` runs on first use, found by name.

mogeflow names no generator itself. A package that generates a corpus declares a
`CorpusBuilder` under the entry-point group `mogeflow.corpora` in its pyproject.toml; mogeflow's
own built-in corpus is declared that way by its `data_prep` package:

    [project.entry-points."mogeflow.corpora"]
    builtin = "data_prep.builtin:CORPUS"

so `data_prep` imports `mogeflow`, never the reverse.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path

ENTRY_POINT_GROUP = "mogeflow.corpora"


@dataclass(frozen=True)
class CorpusBuilder:
    """How to generate one named corpus.

    Attributes:
        name: the source name `load_dataset` takes (e.g. "builtin").
        build: `build(out_dir, size=..., seed=...)` writes a HumanML3D-layout folder into the
            new or empty `out_dir` and returns it.
        version: the generator's version, stored with every folder it builds; a folder built
            by another version warns on load.
    """

    name: str
    build: Callable[..., Path]
    version: str


_FOUND: dict[str, CorpusBuilder] = {}


def corpus_builder(name: str) -> CorpusBuilder:
    """The installed `CorpusBuilder` called `name` (loaded once, then remembered).

    Raises:
        LookupError: no installed package declares `name` under `mogeflow.corpora`.
        ValueError: several packages declare it.
        TypeError: the declared object is not a `CorpusBuilder` of that name.
    """
    if name in _FOUND:
        return _FOUND[name]
    declared = {ep.value: ep for ep in entry_points(group=ENTRY_POINT_GROUP, name=name)}
    if not declared:
        raise LookupError(
            f"no corpus builder {name!r} is installed: no package declares one under the "
            f"entry-point group {ENTRY_POINT_GROUP!r}. mogeflow declares 'builtin' in its "
            "pyproject.toml; an install older than that declaration lacks it: reinstall "
            "(pip install -e . in the checkout, or make venv)")
    if len(declared) > 1:
        raise ValueError(f"several packages declare the corpus builder {name!r} under "
                         f"{ENTRY_POINT_GROUP!r}: {sorted(declared)}; uninstall all but one")
    (entry,) = declared.values()
    builder = entry.load()
    if not isinstance(builder, CorpusBuilder) or builder.name != name:
        raise TypeError(f"entry point {name} = {entry.value!r} in {ENTRY_POINT_GROUP!r} must "
                        f"name a CorpusBuilder called {name!r}, got {builder!r}")
    _FOUND[name] = builder
    return builder
