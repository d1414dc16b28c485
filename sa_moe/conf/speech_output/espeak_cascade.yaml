# The cascade baseline (sa_moe/plugins/speech_out/cascade.py): each block's decoded words spoken by
# espeak-ng with the model's voice, with the same per-block budget and backlog (not end to end).
_plugin_: espeak_cascade
block_seconds: ${layout.block_seconds}
speaker: null        # Speaker fields; null: render.MODEL_VOICE (en-us, 175 wpm)
margin_ms: 40.0      # silence kept around each block's words
