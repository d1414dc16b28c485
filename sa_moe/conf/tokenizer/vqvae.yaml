# The small VQ-VAE trainable on CPU (python -m sa_moe.plugins.vision.train_vqvae); a checkpoint dir.
_plugin_: vqvae
_call_: from_pretrained
directory: ${paths.image_tokenizer}
