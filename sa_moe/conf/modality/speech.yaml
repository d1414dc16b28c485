# The built-in `speech` ModalitySpec (sa_moe.sequence.modality): content kind, boundary tokens, role.
_plugin_: speech
