"""bench/tokenizer_gap.py: the quality rows it joins, and a --quality file that is not there."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import RESULTS  # noqa: E402
from bench.tokenizer_gap import main, with_quality  # noqa: E402


def test_each_tokenizer_gets_its_own_floor_and_prior_from_the_quality_result():
    rows = with_quality({"partvq": {}, "rvq": {}},
                        RESULTS / "quality_cpu_temporal4_10000.json")
    assert rows["partvq"] == {"reconstruction_fid": 0.151, "prior_fid": 0.349,
                              "prior_over_floor": 2.31}
    assert rows["rvq"] == {"reconstruction_fid": 0.099, "prior_fid": 0.313,
                           "prior_over_floor": 3.16}
    # a PartVQ-only result has no RVQ rows: the ResidualVQ keeps none rather than wrong ones
    alone = with_quality({"partvq": {}, "rvq": {}},
                         RESULTS / "quality_cpu_partvq_only_temporal4_10000.json")
    assert alone["rvq"] == {} and alone["partvq"]["prior_fid"] == 0.349


def test_a_missing_quality_file_is_refused_before_anything_is_measured(tmp_path, capsys):
    missing = tmp_path / "quality_cpu.json"
    with pytest.raises(SystemExit) as stop:
        main(["--partvq", str(tmp_path / "no_partvq"), "--rvq", str(tmp_path / "no_rvq"),
              "--quality", str(missing)])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert f"--quality {missing}: no such file" in err and "bench/quality.py" in err
