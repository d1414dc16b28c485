# @package _global_
# The speech expert alone (stage 1: the speech LLM with its streaming encoder and adapter, on ASR
# and spoken QA): one expert, speech in, text out.
defaults:
  - /expert@experts.speech: speech_llm
  - /encoder@encoders.speech: mamba_streaming
  - /encoder@encoders.speech_frontend: speech_frontend
  - override /layout: speech_alone_1s

name: speech_alone
model:
  experts: [speech]
modalities:
  image: null
  action: null
