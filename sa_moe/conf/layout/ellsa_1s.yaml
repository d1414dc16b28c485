# ELLSA's 1 s time block (paper appendix A; FACTS.md "ELLSA as released"):
#   <bop>prompt<eop> | per block: <bos>{5 speech embeddings}<eos> <boi>{front}<eoi> <boi>{wrist}<eoi>
#                      <bot>{<= 8 text ids | <silence>}<eot> <boa>{FAST ids, 10 frames}<eoa>
# Built-in modalities supply boundary tokens, content kind and role; `variant` maps roles to experts
# (two | sva | sta | four | dense; see sa_moe.sequence.layout.EXPERT_VARIANTS).
# history: blocks kept counting the one being built (null = all); 2 = previous + current block.
name: ellsa_1s
block_seconds: 1.0
mode: default          # the speech-only block differs in segments: layout=<this>_speech_only
variant: two
prompt: true           # <|prompt_start|> ids <|prompt_end|>, text role
segments:
  - {name: speech_in, modality: speech, io: input, budget: 5, history: null, fill: empty}
  - {name: image_front, modality: image, io: input, budget: 625, history: 2, fill: empty, active_in: [default]}
  - {name: image_wrist, modality: image, io: input, budget: 625, history: 2, fill: empty, active_in: [default]}
  - {name: text_out, modality: text, io: output, budget: 8, history: null, fill: silence}
  - name: action_out
    modality: action
    io: output
    budget: 10         # frames per block (10 actions at 10 Hz); the FAST id count varies
    history: 2
    fill: dummy_action
    fill_value: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]
    active_in: [default]
