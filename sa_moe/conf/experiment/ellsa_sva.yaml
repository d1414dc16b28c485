# @package _global_
# 3 experts: speech+text | vision | action (the paper's expert-count ablation, split 1).
# The vision and action experts are initialised from the same model (UniVLA), as in the paper.
defaults:
  - /expert@experts.speech: speech_llm
  - /expert@experts.vision: univla_libero
  - /expert@experts.action: univla_libero
  - /encoder@encoders.speech: mamba_streaming
  - /encoder@encoders.speech_frontend: speech_frontend

name: ellsa_sva
model:
  experts: [speech, vision, action]
layout:
  variant: sva
