# @package _global_
# ELLSA with touch: 3 experts, speech+text | vision+action | touch (force/torque).
#   sa-moe describe experiment=ellsa_touch
defaults:
  - /expert@experts.speech: speech_llm
  - /expert@experts.action: univla_libero
  - /expert@experts.touch: touch_llm
  - /encoder@encoders.speech: mamba_streaming
  - /encoder@encoders.touch: force_mlp
  - /encoder@encoders.speech_frontend: speech_frontend
  - /modality@modalities.touch: touch
  - override /layout: ellsa_touch_1s

name: ellsa_touch
model:
  experts: [speech, action, touch]
