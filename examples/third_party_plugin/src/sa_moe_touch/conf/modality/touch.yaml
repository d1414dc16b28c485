# The touch modality: reads the observation `key` as a series (every reading of the block's control
# steps), at the rate the env declares for it, through the force/torque encoder.
_plugin_: touch
_refs_:
  encoder: encoders.touch
key: robot0_gripper_force_torque
