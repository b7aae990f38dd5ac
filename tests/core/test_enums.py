"""The one mapping between the panel's choices and the core's names (``deform_addon.enums``), bpy-free."""

import pytest

from deform_addon import enums
from deform_addon.core import ROTATIONS, STAGES


@pytest.mark.parametrize(("items", "core_names"), [(enums.STAGE_ITEMS, STAGES), (enums.ROTATION_ITEMS, ROTATIONS)])
def test_every_panel_choice_is_one_core_name_and_back(items, core_names):
    identifiers = [identifier for identifier, _label, _description in items]
    assert sorted(enums.to_core(identifier) for identifier in identifiers) == sorted(core_names)
    assert [enums.to_panel(enums.to_core(identifier)) for identifier in identifiers] == identifiers


def test_the_panel_texts_speak_to_an_artist():
    """No course exercise in the tooltips: the method without options is "the original method"."""
    texts = [text for items in (enums.STAGE_ITEMS, enums.ROTATION_ITEMS) for item in items for text in item[1:]]
    assert not [text for text in texts if "course" in text.lower()]
    assert any("the original method" in text for text in texts)
