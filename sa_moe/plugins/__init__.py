"""First-party plugins. Each subpackage registers itself through ``sa_moe.registry`` hooks in its
``plugin.py``, exactly as a third-party package would."""
