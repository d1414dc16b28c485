# The built-in `image` ModalitySpec (sa_moe.sequence.modality): content kind, boundary tokens, role.
_plugin_: image
