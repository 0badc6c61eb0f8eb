"""``ductd bench explore --seeds N``: the summary of a world's runs over several seeds."""

from __future__ import annotations

import pytest

from ductd.cli import build_parser
from ductd.mission.bench import seed_summary


def _report(outcome: str, explored: float, collisions: int = 0, ret: float = 0.05) -> dict:
    return {
        "world": "y_junction",
        "explorer": "mapedge",
        "outcome": outcome,
        "explored_fraction": explored,
        "collisions": collisions,
        "falls": 0,
        "return_error_m": ret,
    }


def test_the_summary_gives_the_spread_and_the_worst_of_the_runs() -> None:
    line = seed_summary(
        [
            _report("complete", 0.994),
            _report("stuck", 0.809, collisions=2, ret=1.25),
            _report("complete", 0.976),
        ]
    )
    assert line.startswith("y_junction       mapedge   3 seeds: 2 complete, 1 stuck;")
    assert "explored 80.9 / 97.6 / 99.4 %" in line
    assert "2 collisions, 0 falls" in line
    assert "return error at most 1.250 m" in line


def test_a_summary_of_no_runs_is_refused() -> None:
    with pytest.raises(ValueError, match="no runs"):
        seed_summary([])


@pytest.mark.parametrize(("text", "why"), [("0", "at least 1"), ("two", "not a whole number")])
def test_a_seed_count_below_one_or_not_a_number_is_refused(
    text: str, why: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as stopped:
        build_parser().parse_args(["bench", "explore", "--seeds", text])
    assert stopped.value.code == 2
    assert why in capsys.readouterr().err


def test_one_seed_is_the_default() -> None:
    args = build_parser().parse_args(["bench", "explore", "straight.toml"])
    assert args.seeds == 1
    assert build_parser().parse_args(["bench", "explore", "--seeds", "5"]).seeds == 5
