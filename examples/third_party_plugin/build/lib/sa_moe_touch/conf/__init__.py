"""Hydra config groups contributed by sa-moe-touch (found through ``sa_moe_config_searchpath``)."""
