# The speech front end (SpeechFrontEnd): 16 kHz audio -> log-mel -> the streaming encoder (encoders.speech) -> frame-concat
# MLP adapter into the speech expert's width; embeddings per block = the layout's speech budget.
_plugin_: speech_frontend
_refs_:
  encoder: encoders.speech
  expert: experts.speech
block:
  _target_: sa_moe.plugins.speech.frontend.SpeechBlockSpec
  block_seconds: ${layout.block_seconds}
  embeddings_per_block: ${layout.segments[0].budget}
freeze_encoder: true
