"""Stage timing keys: one spelling, split the same way by every consumer."""

import pytest

from deco_core.stages import Pass, Stage, split_stage_key, stage_key


def test_the_first_pass_keys_its_stages_by_name_and_other_passes_prefix_theirs():
    assert stage_key(Stage.MATCH) == "match" and stage_key(Stage.TOTAL) == "total"
    assert stage_key(Stage.MATCH, Pass.REFINED) == "refined.match"
    assert stage_key(Stage.PNP, Pass.FULL) == "full.pnp"


@pytest.mark.parametrize("stage", list(Stage))
@pytest.mark.parametrize("run", list(Pass))
def test_a_key_splits_back_into_its_pass_and_stage(stage, run):
    assert split_stage_key(stage_key(stage, run)) == (run, stage)


def test_a_key_that_is_no_stage_is_refused():
    with pytest.raises(ValueError):
        split_stage_key("match_refine")
