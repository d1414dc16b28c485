# ELLSA's 1 s block plus a touch segment: 4 force/torque embeddings per block, kept for the last
# 2 blocks, routed to the touch expert. The registered `touch` modality supplies its boundary tokens
# and content kind, like any built-in one.
name: ellsa_touch_1s
block_seconds: 1.0
mode: default
experts: [speech, action, touch]
prompt: {modality: prompt, io: input, expert: speech}
segments:
  - {name: speech_in, modality: speech, io: input, budget: 5, history: null, fill: empty, expert: speech}
  - {name: touch_in, modality: touch, io: input, budget: 4, history: 2, fill: empty}
  - {name: image_front, modality: image, io: input, budget: 625, history: 2, fill: empty, active_in: [default], expert: action}
  - {name: image_wrist, modality: image, io: input, budget: 625, history: 2, fill: empty, active_in: [default], expert: action}
  - {name: text_out, modality: text, io: output, budget: 8, history: null, fill: silence, expert: speech}
  - name: action_out
    modality: action
    expert: action
    io: output
    budget: 10
    history: 2
    fill: dummy_action
    fill_value: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]
    active_in: [default]
