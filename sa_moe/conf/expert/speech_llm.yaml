# The speech(+text) expert's LLM: Llama-3.1-8B-Instruct in the paper (32 layers, hidden 4096,
# 32 heads, 8 KV heads, Llama-3.1 RoPE scaling). size=paper loads paths.speech_llm;
# size=tiny builds size.models.speech_llm with random weights.
source: speech_llm
description: Llama-3.1-8B-Instruct (speech and text)
lora:
  rank: ${size.lora_rank}    # paper: 256
  alpha: ${size.lora_rank}   # alpha = rank: scale 1.0
  dropout: 0.05
  target_modules: [q_proj, k_proj, v_proj]
