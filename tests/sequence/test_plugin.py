import pytest

from sa_moe.registry import PluginManager
from sa_moe.sequence import modality


@pytest.fixture
def manager():
    return PluginManager(autoload_entry_points=False)


def test_modalities_registered_through_the_hook(manager):
    assert manager.lookup("modality", "speech") is modality.SPEECH
    assert manager.lookup("modality", "image") is modality.IMAGE
    assert manager.lookup("modality", "text") is modality.TEXT
    assert manager.lookup("modality", "action") is modality.ACTION
    entry = manager.entry("modality", "text")
    assert "sa_moe.sequence" in entry.source and "<|silence|>" in entry.meta["description"]
    conflicts = [p for p in manager.problems if "sa_moe.sequence" in str(p)]
    assert conflicts == []
