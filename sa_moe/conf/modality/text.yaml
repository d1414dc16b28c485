# The text modality (sa_moe.plugins.text.modality): the model's words and the system prompt.
_plugin_: text
_refs_:
  tokenizer: tokenizers.text
