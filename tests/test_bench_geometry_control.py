"""bench/geometry_control.py: the figure over the committed shuffled-codebook results."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.geometry_control import RESULTS, figure  # noqa: E402


def test_the_figure_shows_each_results_real_and_shuffled_fid():
    import matplotlib

    matplotlib.use("Agg")
    records = [json.loads(p.read_text()) for p in sorted(RESULTS.glob("geometry_control*.json"))]
    assert len(records) >= 3
    ax = figure(records).axes[0]
    assert ax.get_yscale() == "log"
    heights = sorted(round(b.get_height(), 6) for b in ax.patches)
    wanted = sorted(round(r["table"]["summary"][row]["FID"]["mean"], 6) for r in records
                    for row in ("MoGeFlow", "MoGeFlow, shuffled codebook"))
    assert heights == pytest.approx(wanted)


def test_an_unknown_lever_is_refused_before_any_training():
    from bench.geometry_control import main

    with pytest.raises(SystemExit, match="'no_such' is not a flow_recipe lever; choose from"):
        main(["--lever", "no_such"])
