# The action modality (sa_moe.plugins.action.modality): FAST ids -> normalised -> raw actions.
_plugin_: action
_refs_:
  tokenizer: tokenizers.action
last_id: ${vocab.fast_last_id}
constrain: true
