# ELLSA's speech-only mode, 1.0 s block (paper appendix A; the released step_onlyspeech):
#   <bop>prompt<eop> | per block: <bos>{5 speech embeddings}<eos> <boi>{question image | nothing}<eoi>
#                      <bot>{<= 8 tokens incl. <silence>}<eot> <boa>{dummy action: FAST ids}<eoa>
# One image slot (empty unless a question image is given, e.g. context-grounded VQA's first block),
# actions always the dummy [0,0,0,0,0,0,-1]; the released code keeps every block (no windows).
name: ellsa_1s_speech_only
block_seconds: 1.0
mode: speech_only
variant: two
prompt: true           # ASR: "Generate a transcript of the speech." QA: "Please answer the question."
segments:
  - {name: speech_in, modality: speech, io: input, budget: 5, history: null, fill: empty}
  - {name: image, modality: image, io: input, budget: 625, history: null, fill: empty}
  - {name: text_out, modality: text, io: output, budget: 8, history: null, fill: silence}
  - name: action_out
    modality: action
    io: output
    budget: 10
    history: null
    fill: dummy_action
    fill_value: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]
    active_in: [default]   # inactive in speech_only: always the dummy action
