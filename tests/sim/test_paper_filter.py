"""benchmarks.paper_filter: its overrides reach the method's settings, and bad --set arguments are refused."""

import pytest

from benchmarks import paper_filter
from phone_app import method


def test_parse_set_reads_parts_and_json_values():
    got = paper_filter.parse_set(["filter.temper_q8=256", "phone.resampler=systematic", "recency.max_range_mm=900"])
    assert got == {"filter": {"temper_q8": 256}, "phone": {"resampler": "systematic"},
                   "recency": {"max_range_mm": 900}}


@pytest.mark.parametrize("bad", ["temper_q8=256", "body.x=1", "filter.temper_q8"])
def test_parse_set_refuses_what_is_not_part_name_value(bad):
    with pytest.raises(ValueError, match="part.name=value"):
        paper_filter.parse_set([bad])


def test_overridden_writes_over_the_method_and_restores_it():
    before = method.settings
    with paper_filter.overridden({"filter": {"floor_q8": 4}}):
        assert method.settings(frozenset()).filter["floor_q8"] == 4
        assert method.settings(frozenset()).filter["use_border"] is False  # the paper's own choices stay
    assert method.settings is before
    assert "floor_q8" not in method.settings(frozenset()).filter


def test_main_exits_2_on_a_bad_set(capsys):
    assert paper_filter.main(["--set", "nonsense"]) == 2
    assert "paper_filter: --set" in capsys.readouterr().err


def test_preload_truth_puts_every_obstacle_on_the_map_with_its_kind():
    from phone_app.recency_map import GATE, WALL, RecencyMap
    from world.arena import load_arena

    arena = load_arena("arena1")
    rmap = RecencyMap(arena.rows, arena.cols)
    paper_filter.preload_truth(rmap, arena.grid)
    assert ((rmap.grid == 255) == (arena.grid > 0)).all()
    assert ((rmap.kind == GATE) == (arena.grid == 2)).all()
    assert ((rmap.kind == WALL) == (arena.grid == 1)).all()
