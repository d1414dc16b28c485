# A touch expert: loads paths.touch_llm if given, else a new Llama-family decoder that copies the
# speech expert's attention geometry (hidden width is free: SA-MoE joins attention geometry only).
_plugin_: touch_llm
match: speech
hidden_size: 48
intermediate_size: 128
vocab_size: 256
