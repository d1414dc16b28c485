# @package _global_
# ELLSA, the paper's model: 2 experts joined by SA-MoE, 1 s time blocks.
#   speech expert (Llama-3.1-8B-Instruct): speech input, text output, the system prompt
#   action expert (UniVLA / Emu3):         front + wrist images, FAST action output
defaults:
  - /expert@experts.speech: speech_llm
  - /expert@experts.action: univla_libero
  - /encoder@encoders.speech: mamba_streaming
  - /encoder@encoders.speech_frontend: speech_frontend

name: ellsa
model:
  experts: [speech, action]
layout:
  variant: two
