# Emu3's VQ-VAE image tokenizer (what ELLSA uses): spatial factor 8, 200x200 -> 25x25 = 625 ids.
_plugin_: emu3_vq
_call_: from_pretrained
directory: ${paths.image_tokenizer}
