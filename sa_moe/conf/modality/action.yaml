# The built-in `action` ModalitySpec (sa_moe.sequence.modality): content kind, boundary tokens, role.
_plugin_: action
