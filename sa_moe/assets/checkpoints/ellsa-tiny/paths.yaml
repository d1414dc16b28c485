# sa-moe export of /work/regen/runs/ship2/stage3/checkpoints/300 (experiment ellsa, size tiny, step 300)
# The whole export (experts, adapter, encoder), at the size it was trained at:
#   sa-moe run experiment=ellsa size=tiny checkpoint=/work/regen/runs/ship2/export
# Each expert alone is a local save_pretrained checkpoint: at size=paper these paths
# load them (the parts above still come from checkpoint=DIR):
#   sa-moe run experiment=ellsa size=paper paths.speech_llm=/work/regen/runs/ship2/export/experts/speech paths.univla_libero=/work/regen/runs/ship2/export/experts/action
paths:
  speech_llm: "/work/regen/runs/ship2/export/experts/speech"
  univla_libero: "/work/regen/runs/ship2/export/experts/action"
