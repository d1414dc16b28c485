# The real CALVIN calvin_env through its adapter (optional extra): needs a dataset split for the
# scene, paths.calvin_dataset=/data/calvin/task_D_D/validation (nothing is downloaded).
_plugin_: calvin
dataset_path: ${paths.calvin_dataset}
task: open_drawer
