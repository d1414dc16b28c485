# The action(+vision) expert: UniVLA (Emu3-Base fine-tuned for LIBERO) in the paper; rope_theta 1e6.
# size=paper loads paths.univla_libero; size=tiny builds size.models.univla_libero.
source: univla_libero
description: UniVLA / Emu3-Base for LIBERO (vision and action)
lora:
  rank: ${size.lora_rank}    # paper: 256
  alpha: ${size.lora_rank}   # alpha = rank: scale 1.0
  dropout: 0.05
  target_modules: [q_proj, k_proj, v_proj]
