# @package _global_
# 3 experts: speech | text | vision+action (the paper's expert-count ablation, split 2).
# The speech and text experts are initialised from the same model (Llama-3.1-8B-Instruct).
defaults:
  - /expert@experts.speech: speech_llm
  - /expert@experts.text: speech_llm
  - /expert@experts.action: univla_libero
  - /encoder@encoders.speech: mamba_streaming
  - /encoder@encoders.speech_frontend: speech_frontend

name: ellsa_sta
model:
  experts: [speech, text, action]
layout:
  variant: sta
