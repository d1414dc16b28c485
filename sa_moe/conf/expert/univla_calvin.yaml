# The CALVIN-specific action expert (UniVLA fine-tuned on CALVIN ABCD->D), used by ellsa_calvin.
source: univla_calvin
description: UniVLA / Emu3-Base for CALVIN (vision and action)
lora:
  rank: ${size.lora_rank}    # paper: 256
  alpha: ${size.lora_rank}   # alpha = rank: scale 1.0
  dropout: 0.05
  target_modules: [q_proj, k_proj, v_proj]
