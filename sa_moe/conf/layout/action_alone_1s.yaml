# The action expert alone (stage 1 at tiny/small size: text-conditioned manipulation): the
# instruction's text ids as the prompt, the two cameras and the action chunk of the 1 s block.
name: action_alone_1s
block_seconds: 1.0
mode: default
experts: [action]
prompt: {modality: prompt, io: input, expert: action}
segments:
  - {name: image_front, modality: image, io: input, budget: 625, history: 2, fill: empty, expert: action}
  - {name: image_wrist, modality: image, io: input, budget: 625, history: 2, fill: empty, expert: action}
  - name: action_out
    modality: action
    expert: action
    io: output
    budget: 10
    history: 2
    fill: dummy_action
    fill_value: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]
