from sa_moe.plugins.action import FastActionTokenizer
from sa_moe.plugins.text import TextTokenizer
from sa_moe.plugins.vision import Emu3ImageTokenizer, VQImageTokenizer
from sa_moe.registry.manager import PluginManager


def test_modality_tokenizers_are_registered_by_name():
    pm = PluginManager(
        builtins=(
            "sa_moe.plugins.action.plugin",
            "sa_moe.plugins.vision.plugin",
            "sa_moe.plugins.text.plugin",
        ),
        autoload_entry_points=False,
    ).load()
    assert pm.problems == []
    assert pm.available("tokenizers") == [
        "default_fast",
        "default_text",
        "default_vqvae",
        "emu3_vq",
        "fast",
        "hf_text",
        "vqvae",
    ]
    assert pm.lookup("tokenizers", "fast") is FastActionTokenizer
    assert pm.lookup("tokenizers", "emu3_vq") is Emu3ImageTokenizer
    assert pm.lookup("tokenizers", "vqvae") is VQImageTokenizer
    assert pm.lookup("tokenizers", "hf_text") == TextTokenizer.from_pretrained
    assert isinstance(pm.lookup("tokenizers", "default_text")(), TextTokenizer)
    assert pm.entry("tokenizers", "fast").meta["modality"] == "action"
