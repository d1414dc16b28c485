# The built-in `text` ModalitySpec (sa_moe.sequence.modality): content kind, boundary tokens, role.
_plugin_: text
