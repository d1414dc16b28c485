# The embedded default text tokenizer: byte-level BPE trained on the shipped corpus (no download).
_plugin_: default_text
