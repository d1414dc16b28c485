"""sa-moe's Hydra SearchPathPlugin, where Hydra's plugin scan looks for it.

Hydra discovers SearchPathPlugins in the ``hydra_plugins`` namespace package; the class itself
lives in ``sa_moe.registry.hydra_searchpath``.
"""

from sa_moe.registry.hydra_searchpath import SaMoeSearchPathPlugin

__all__ = ["SaMoeSearchPathPlugin"]
