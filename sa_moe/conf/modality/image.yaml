# The image modality (sa_moe.plugins.vision.modality): camera frames -> VQ ids + offset.
# cameras: image segment -> camera role; the env maps roles to its observation keys (Env.cameras).
_plugin_: image
_refs_:
  tokenizer: tokenizers.image
cameras: {image_front: front, image_wrist: wrist, image: null}   # null: no live stream (a question image comes from the task)
offset: ${vocab.image_offset}
