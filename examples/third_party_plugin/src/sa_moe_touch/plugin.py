"""The plugin module sa-moe loads through the entry point ``touch = "sa_moe_touch.plugin"``.

Each hook receives a ``register(name, target, **meta)`` callback; targets are lazy
``"module:attr"`` strings, imported only when a config uses the name.
"""

from __future__ import annotations

from sa_moe.registry import hookimpl


@hookimpl
def sa_moe_register_modalities(register):
    register(
        "touch",
        "sa_moe_touch.modality:TouchModality",
        description="gripper force/torque series in: encoder embeddings, <|touch_start|>..<|touch_end|>",
    )


@hookimpl
def sa_moe_register_encoders(register):
    register(
        "force_mlp",
        "sa_moe_touch.encoder:ForceTorqueEncoder",
        description="force/torque windows -> statistics -> MLP, streaming per block",
    )


@hookimpl
def sa_moe_register_experts(register):
    register(
        "touch_llm",
        "sa_moe_touch.expert:build_touch_expert",
        description="a Llama-family touch expert matching the other experts' attention geometry",
    )


@hookimpl
def sa_moe_config_searchpath():
    # config groups: expert/touch_llm, encoder/force_mlp, modality/touch,
    # layout/ellsa_touch_1s, experiment/ellsa_touch
    return ["pkg://sa_moe_touch.conf"]
