# The speech modality (sa_moe.plugins.speech.modality): the user's audio -> front-end embeddings.
_plugin_: speech
_refs_:
  frontend: encoders.speech_frontend
