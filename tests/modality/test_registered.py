from sa_moe.plugins.action.modality import ActionModality
from sa_moe.plugins.speech.modality import SpeechModality
from sa_moe.plugins.text.modality import TextModality
from sa_moe.plugins.vision.modality import ImageModality
from sa_moe.registry import PluginManager
from sa_moe.sequence import modality


def test_first_party_modalities_are_ordinary_registered_plugins():
    manager = PluginManager(autoload_entry_points=False)
    for name, cls, spec in (
        ("speech", SpeechModality, modality.SPEECH),
        ("image", ImageModality, modality.IMAGE),
        ("text", TextModality, modality.TEXT),
        ("action", ActionModality, modality.ACTION),
    ):
        assert manager.lookup("modality", name) is cls and cls.spec is spec
        assert (
            f"sa_moe.plugins.{'vision' if name == 'image' else name}"
            in manager.entry("modality", name).source
        )
    assert "<|silence|>" in manager.entry("modality", "text").meta["description"]
    assert manager.problems == []
